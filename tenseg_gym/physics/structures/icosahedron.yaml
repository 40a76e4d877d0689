# 6-bar tensegrity icosahedron (expanded octahedron): three pairs of parallel
# 1 m bars, 0.5 m apart, held by 24 equal actuated cables. Rest lengths from the
# force-density method (bars carry -1.5 times the cable force density).
name: icosahedron
dim: 3
node_mass: 0.2
nodes:
  ypa: [0.0, -0.5, 0.25]
  ypb: [0.0, 0.5, 0.25]
  yma: [0.0, -0.5, -0.25]
  ymb: [0.0, 0.5, -0.25]
  zpa: [0.25, 0.0, -0.5]
  zpb: [0.25, 0.0, 0.5]
  zma: [-0.25, 0.0, -0.5]
  zmb: [-0.25, 0.0, 0.5]
  xpa: [-0.5, 0.25, 0.0]
  xpb: [0.5, 0.25, 0.0]
  xma: [-0.5, -0.25, 0.0]
  xmb: [0.5, -0.25, 0.0]
pair_groups:
  bar: [[ypa, ypb], [yma, ymb], [zpa, zpb], [zma, zmb], [xpa, xpb], [xma, xmb]]
  cable:
    - [ypa, zpb]
    - [ypa, zmb]
    - [xma, ypa]
    - [xmb, ypa]
    - [ypb, zpb]
    - [ypb, zmb]
    - [xpa, ypb]
    - [xpb, ypb]
    - [yma, zpa]
    - [yma, zma]
    - [xma, yma]
    - [xmb, yma]
    - [ymb, zpa]
    - [ymb, zma]
    - [xpa, ymb]
    - [xpb, ymb]
    - [xpb, zpa]
    - [xmb, zpa]
    - [xpb, zpb]
    - [xmb, zpb]
    - [xpa, zma]
    - [xma, zma]
    - [xpa, zmb]
    - [xma, zmb]
builders:
  bar: {kind: bar, stiffness: 2000.0, damping: 2.0}
  cable: {kind: cable, stiffness: 200.0, damping: 0.5, actuated: true}
prestress: {group: cable, force_density: 20.0}
defaults: {damping: axial}
