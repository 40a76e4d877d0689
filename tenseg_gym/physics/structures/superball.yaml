# SUPERball: NASA Ames' 6-bar tensegrity icosahedron robot, with the figures of NTRT's
# model of it (NASA Tensegrity Robotics Toolkit, resources/YamlStructures/BaseStructures/
# SuperBall.yaml and src/examples/SUPERball/T6Model.cpp; NTRT works in decimetres,
# gravity 98.1 dm/s^2, converted here to SI):
#   rods 16.84 dm = 1.684 m long, radius 0.31 dm = 0.031 m (the node sphere radius here);
#   rod density 0.688 kg/dm^3 -> 3.5 kg per rod ("SUPERball v1.5, mass = 3.5 kg per
#   strut", T6Model.cpp), lumped as 1.75 kg at each end;
#   24 actuated cables, stiffness 613 N/m, damping 200 N s/m, pretension 2452 kg dm/s^2
#   = 245.2 N (NTRT's tgBasicActuatorInfo parameters; N/m and N s/m are the same numbers
#   in kg/s^2 and kg/s whatever the length unit).
# Geometry: NTRT starts its rods 1.5 m apart and lets the cables pull the shape; here the
# nodes are the equal-tension equilibrium of the same six rods (parallel rods half a rod
# length apart, the shape of icosahedron.yaml scaled to 1.684 m rods), with the cable rest
# lengths that give 245.2 N in each cable there (force density 245.2 N / 1.0312 m).
# NTRT's rods are rigid; here each is a stiff bar (1e5 N/m) between its two end masses.
name: superball
dim: 3
node_mass: 1.75
node_radius: 0.031
nodes:
  ypa: [0.0000, -0.8420, 0.4210]
  ypb: [0.0000, 0.8420, 0.4210]
  yma: [0.0000, -0.8420, -0.4210]
  ymb: [0.0000, 0.8420, -0.4210]
  zpa: [0.4210, 0.0000, -0.8420]
  zpb: [0.4210, 0.0000, 0.8420]
  zma: [-0.4210, 0.0000, -0.8420]
  zmb: [-0.4210, 0.0000, 0.8420]
  xpa: [-0.8420, 0.4210, 0.0000]
  xpb: [0.8420, 0.4210, 0.0000]
  xma: [-0.8420, -0.4210, 0.0000]
  xmb: [0.8420, -0.4210, 0.0000]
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
  bar: {kind: bar, stiffness: 100000.0, damping: 20.0}
  cable: {kind: cable, stiffness: 613.0, damping: 200.0, actuated: true}
prestress: {group: cable, force_density: 237.7731}
defaults: {damping: axial}
