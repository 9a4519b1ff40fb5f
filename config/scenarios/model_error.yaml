# The true plant apart from the model: the plant_node section's Table 1 values (and its dampers c1, c2)
# change, the /** section the identifier and the controller use keeps the model of Table 1.
base: ../avc.yaml
duration: 20.0
sets:
  single_parameter:
    description: each parameter +-10 % alone, and c1 or c2 = 2 N s/m, exact sensing
    cases:
      - {name: m1 -10%, set: {plant_node.m1: 9.0}}
      - {name: m1 +10%, set: {plant_node.m1: 11.0}}
      - {name: m2 -10%, set: {plant_node.m2: 1.8}}
      - {name: m2 +10%, set: {plant_node.m2: 2.2}}
      - {name: k1 -10%, set: {plant_node.k1: 900.0}}
      - {name: k1 +10%, set: {plant_node.k1: 1100.0}}
      - {name: k2 -10%, set: {plant_node.k2: 180.0}}
      - {name: k2 +10%, set: {plant_node.k2: 220.0}}
      - {name: k1p -10%, set: {plant_node.k1p: 90.0}}
      - {name: k1p +10%, set: {plant_node.k1p: 110.0}}
      - {name: k2p -10%, set: {plant_node.k2p: 45.0}}
      - {name: k2p +10%, set: {plant_node.k2p: 55.0}}
      - {name: c1 = 2, set: {plant_node.c1: 2.0}}
      - {name: c2 = 2, set: {plant_node.c2: 2.0}}
  corners:
    description: the 64 corners of +-10 % on m1, m2, k1, k2, k1p, k2p, with c1 = c2 = 2 N s/m, exact sensing
    set: {plant_node.c1: 2.0, plant_node.c2: 2.0}
    grid:
      plant_node.m1: [9.0, 11.0]
      plant_node.m2: [1.8, 2.2]
      plant_node.k1: [900.0, 1100.0]
      plant_node.k2: [180.0, 220.0]
      plant_node.k1p: [90.0, 110.0]
      plant_node.k2p: [45.0, 55.0]
