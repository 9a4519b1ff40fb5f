# The honest failure case: a second harmonic (1 N at 24 rad/s) added to f = 2 sin(12 t) N. The identifier's
# model (eq. 16) has one harmonic; nothing in the library claims to cancel this one.
base: ../avc.yaml
duration: 20.0
sets:
  two_harmonics:
    description: 2 sin(12 t) + 1 sin(24 t) N, outside the single-harmonic model
    set:
      plant_node.disturbance_second_amplitude: 1.0
      plant_node.disturbance_second_frequency: 24.0
