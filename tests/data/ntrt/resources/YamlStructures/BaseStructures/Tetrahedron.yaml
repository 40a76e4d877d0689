nodes:
  center: [0, 10, 0]
  front: [10, 20, 10]
  right: [10, 0, -10]
  back: [-10, 20, -10]
  left: [-10, 0,10]

pair_groups:
  rod:
    - [center, front]
    - [center, right]
    - [center, back]
    - [center, left]

builders:
  rod:
    class: tgRodInfo
    parameters:
      density: 0.014
      radius: 0.5
