# No disturbance at all: no omega should be latched, and the tracking is that of the feedback alone.
base: ../avc.yaml
duration: 20.0
sets:
  zero_disturbance:
    description: f = 0
    set: {plant_node.disturbance_amplitude: 0.0}
