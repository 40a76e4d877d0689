# 3-bar tensegrity prism (simplex): two triangles of cables turned by 150 degrees,
# the twist at which the prism admits a self-stress, joined by three bars and
# three (actuated) vertical cables. Rest lengths from the force-density method.
name: prism
dim: 3
node_mass: 0.2
nodes:
  b0: [0.5, 0.0, 0.0]
  b1: [-0.25, 0.4330127018922193, 0.0]
  b2: [-0.25, -0.4330127018922193, 0.0]
  t0: [-0.4330127018922193, 0.25, 0.8]
  t1: [0.0, -0.5, 0.8]
  t2: [0.4330127018922193, 0.25, 0.8]
pair_groups:
  bar: [[b0, t0], [b1, t1], [b2, t2]]
  vertical: [[b0, t2], [b1, t0], [b2, t1]]
  ring: [[b0, b1], [b1, b2], [b2, b0], [t0, t1], [t1, t2], [t2, t0]]
builders:
  bar: {kind: bar, stiffness: 2000.0, damping: 2.0}
  vertical: {kind: cable, stiffness: 200.0, damping: 0.5, actuated: true}
  ring: {kind: cable, stiffness: 200.0, damping: 0.5}
prestress: {group: vertical, force_density: 20.0}
defaults: {damping: axial}
