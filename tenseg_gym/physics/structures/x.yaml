# Planar X tensegrity: two crossing bars held by four one-sided cables,
# prestressed so that the 0.5 m x 0.8 m rectangle is an equilibrium.
name: x
dim: 2
node_mass: 0.2
nodes:
  n1: [0.0, 0.0]
  n2: [0.5, 0.0]
  n3: [0.0, 0.8]
  n4: [0.5, 0.8]
pair_groups:
  cable: [[n1, n2], [n1, n3], [n2, n4], [n3, n4]]
  bar: [[n1, n4], [n2, n3]]
builders:
  cable: {kind: cable, stiffness: 200.0, damping: 0.5, actuated: true}
  bar: {kind: bar, stiffness: 2000.0, damping: 2.0}
prestress: {group: cable, force_density: 20.0}
defaults: {damping: axial}
