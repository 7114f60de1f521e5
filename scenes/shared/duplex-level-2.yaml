# Duplex apartment (buildingSMART sample, IFC2X3; ../shared/data/ifc, see its README), unit A, level 2:
# bedroom 2, the hallway, bathroom 2 and bedroom 1, through their doorways.
# For measuring the automatic alignment on a real model (issue 22); needs ../shared, so not bundled.
name: duplex-level-2
building:
  ifc: ../../../shared/data/ifc/duplex.ifc
  storey: Level 2
survey:
  path_m: [[6.0, -14.5], [6.89, -12.4], [6.89, -11.0], [6.85, -8.38], [5.6, -8.38], [5.6, -9.8], [5.6, -8.38],
           [6.85, -8.38], [6.91, -6.9], [6.91, -6.19], [6.6, -4.0], [6.0, -2.0]]
  camera_height_m: 1.6
  spacing_m: 0.5
  resolution: [2048, 1024]
  surveyor: true
render: {look: real, wall_texture: 0.4}
assets: []
seed: 23
