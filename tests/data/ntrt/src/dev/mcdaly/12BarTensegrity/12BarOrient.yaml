substructures:
  12BarCube:
    path: ./12BarCube.yaml
    translation: [0, 25, 0]
    rotation:
      axis: [1, 1, 0]
      angle: 0
    scale: 2
