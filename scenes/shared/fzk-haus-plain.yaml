# FZK-Haus (KIT, IFC4; ../shared/data/ifc, see its README for the licence), ground floor, the walk of fzk-haus.yaml with
# plain painted walls over a textured floor (issue 17): how the automatic alignment does on a real model's plain walls
# (tools/measure_alignment.py scenes/shared/fzk-haus-plain.yaml); needs ../shared, so not bundled.
name: fzk-haus-plain
building:
  ifc: ../../../shared/data/ifc/AC20-FZK-Haus.ifc
  storey: Erdgeschoss
survey:
  path_m: [[1.5, 1.5], [3.0, 2.5], [4.6, 3.3], [5.66, 4.9], [5.66, 7.6], [5.66, 4.9], [2.05, 4.9], [2.05, 7.9],
           [2.05, 4.9], [8.0, 5.0], [9.6, 7.0], [8.0, 5.0], [6.8, 4.7], [6.4, 3.4], [8.5, 2.4], [10.5, 1.6]]
  camera_height_m: 1.6
  spacing_m: 0.5
  resolution: [2048, 1024]
  surveyor: true
render: {look: real, wall_texture: 0.0, floor_texture: 1.0}
assets: []
seed: 21
