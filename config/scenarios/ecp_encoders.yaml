# The ECP Model 210's encoders (226,630 counts/m), positions only (velocities from positions), for
# omega = 8, 12, 16 rad/s and 12 phases of the disturbance (k 2 pi / 12, k = 0..11).
base: ../avc.yaml
duration: 20.0
set:
  plant_node.encoder_counts_per_meter: 226630.0
  plant_node.velocity_from_positions: true
sets:
  ecp_encoders:
    description: 226,630 counts/m, no velocity sensor, omega 8 / 12 / 16 rad/s x 12 phases
    grid:
      plant_node.disturbance_frequency: [8.0, 12.0, 16.0]
      plant_node.disturbance_phase: [0.0, 0.5235987755982988, 1.0471975511965976, 1.5707963267948966,
        2.0943951023931953, 2.6179938779914944, 3.141592653589793, 3.665191429188092, 4.1887902047863905,
        4.71238898038469, 5.235987755982989, 5.759586531581287]
  ecp_encoders_model_error_step:
    description: encoders + the corner m1, k1, k1p +10 %, m2, k2, k2p -10 %, c1 = c2 = 2 + the 12 -> 15 rad/s step
    duration: 22.0
    set:
      plant_node.m1: 11.0
      plant_node.m2: 1.8
      plant_node.k1: 1100.0
      plant_node.k2: 180.0
      plant_node.k1p: 110.0
      plant_node.k2p: 45.0
      plant_node.c1: 2.0
      plant_node.c2: 2.0
      plant_node.disturbance_profile: step
      plant_node.disturbance_change_time: 12.0
      plant_node.disturbance_frequency_final: 15.0
