# The planar X tensegrity of the paper's simulation study (Section VI), exactly:
# all six node pairs are two-sided springs with mu = 0.5 N/m, rho = 1 m,
# gamma = 0.2 N s/m and the paper's vector damping. The paper gives no masses:
# 1 kg per node is our choice. This configuration is NOT an equilibrium.
name: x-paper
dim: 2
node_mass: 1.0
nodes:
  n1: [0.0, 0.0]
  n2: [0.5, 0.0]
  n3: [0.0, 0.8]
  n4: [0.5, 0.8]
pair_groups:
  cable: [[n1, n2], [n1, n3], [n2, n4], [n3, n4]]
  bar: [[n1, n4], [n2, n3]]
builders:
  cable: {kind: spring, stiffness: 0.5, rest_length: 1.0, damping: 0.2, actuated: true}
  bar: {kind: bar, stiffness: 0.5, rest_length: 1.0, damping: 0.2}
defaults: {damping: vector}
