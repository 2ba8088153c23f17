# The shipped handle models (built by build_models.py; metres, model origin at the grip end).
models:
  umichhandle:
    file: umichhandle.ply
    units: m
    diameter: 0.228749
    symmetry:
      discrete:
      - axis: [0, 1, 0]
        angle_deg: 180
      continuous: []
  soihandle:
    file: soihandle.ply
    units: m
    diameter: 0.127088
    symmetry:
      discrete: []
      continuous:
      - [0, 1, 0]
  whoihandle:
    file: whoihandle.ply
    units: m
    diameter: 0.229422
    symmetry:
      discrete:
      - axis: [0, 1, 0]
        angle_deg: 180
      continuous: []
