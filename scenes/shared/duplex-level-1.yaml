# Duplex apartment (buildingSMART sample, IFC2X3; ../shared/data/ifc, see its README), unit A, level 1:
# living room, foyer, bathroom and kitchen (between the counters), with the model's furniture and stair.
# For measuring the automatic alignment on a real model (issue 22); needs ../shared, so not bundled.
name: duplex-level-1
building:
  ifc: ../../../shared/data/ifc/duplex.ifc
  storey: Level 1
survey:
  path_m: [[2.0, -16.0], [4.5, -15.0], [5.5, -13.3], [6.9, -13.0], [6.9, -9.67], [5.4, -9.2], [6.9, -9.67],
           [6.9, -11.5], [1.5, -11.5]]
  camera_height_m: 1.6
  spacing_m: 0.5
  resolution: [2048, 1024]
  surveyor: true
render: {look: real, wall_texture: 0.4}
assets: []
seed: 22
