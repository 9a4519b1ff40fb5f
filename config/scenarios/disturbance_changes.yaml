# Disturbances that change during the run (phase-continuous; plant_node.disturbance_profile). The steady
# window starts 8 s after the change, so the runs go on past it; metrics.json adds reconverge_time_50um and
# reconverge_time_10um (s after the change until the true tracking error stays below 50 um and 10 um).
base: ../avc.yaml
sets:
  frequency_step:
    description: 12 -> 15 rad/s at 12 s, nominal plant and the corner m1, k1, k1p +10 %, m2, k2, k2p -10 %, c = 2
    duration: 22.0
    set:
      plant_node.disturbance_profile: step
      plant_node.disturbance_change_time: 12.0
      plant_node.disturbance_frequency_final: 15.0
    cases:
      - {name: nominal}
      - name: worst corner
        set:
          plant_node.m1: 11.0
          plant_node.m2: 1.8
          plant_node.k1: 1100.0
          plant_node.k2: 180.0
          plant_node.k1p: 110.0
          plant_node.k2p: 45.0
          plant_node.c1: 2.0
          plant_node.c2: 2.0
  amplitude_step:
    description: 2 -> 3 N at 12 s
    duration: 22.0
    set:
      plant_node.disturbance_profile: step
      plant_node.disturbance_change_time: 12.0
      plant_node.disturbance_amplitude_final: 3.0
  chirp:
    description: 10 -> 14 rad/s linearly over 0..20 s, then 14 rad/s (the steady window is [28, 30] s)
    duration: 30.0
    set:
      plant_node.disturbance_profile: chirp
      plant_node.disturbance_change_time: 20.0
      plant_node.disturbance_frequency: 10.0
      plant_node.disturbance_frequency_final: 14.0
