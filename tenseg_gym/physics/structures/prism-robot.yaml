# A 3-bar tensegrity prism robot of realistic size: 0.36 m bars with spherical end caps
# of 0.0175 m radius, 0.3 kg per bar (0.15 kg per end), 9 cables all actuated. The
# scale is that of the 3-bar robots of the tensegrity locomotion work in MuJoCo and
# differentiable physics (UC Berkeley's 3-bar robot: rods of about 0.3-0.4 m with
# spherical end caps and cable motors, e.g. Tong et al., RA-L 2025, and its MuJoCo
# models); the figures here are of that order, chosen, not copied from one published
# table. Geometry: prism.yaml (twist 150 degrees, the self-stressed prism) scaled by
# 0.2870 so that the bars are 0.36 m; cable stiffness 300 N/m with a force density of
# 40 N/m on the vertical cables (prestress from the force-density method).
name: prism-robot
dim: 3
node_mass: 0.15
node_radius: 0.0175
nodes:
  b0: [0.14351800552851268, 0.0, 0.0]
  b1: [-0.07175900276425634, 0.12429023868816749, 0.0]
  b2: [-0.07175900276425634, -0.12429023868816749, 0.0]
  t0: [-0.12429023868816749, 0.07175900276425634, 0.2296288088456203]
  t1: [0.0, -0.14351800552851268, 0.2296288088456203]
  t2: [0.12429023868816749, 0.07175900276425634, 0.2296288088456203]
pair_groups:
  bar: [[b0, t0], [b1, t1], [b2, t2]]
  vertical: [[b0, t2], [b1, t0], [b2, t1]]
  ring: [[b0, b1], [b1, b2], [b2, b0], [t0, t1], [t1, t2], [t2, t0]]
builders:
  bar: {kind: bar, stiffness: 20000.0, damping: 5.0}
  vertical: {kind: cable, stiffness: 300.0, damping: 2.0, actuated: true}
  ring: {kind: cable, stiffness: 300.0, damping: 2.0, actuated: true}
prestress: {group: vertical, force_density: 40.0}
defaults: {damping: axial}
