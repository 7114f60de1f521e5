# A small, fast scene for tests: the south and east corridors of a small loop, 12 assets.
name: smoke
building:
  generate: {kind: corridor-loop, length_m: 14.0, depth_m: 8.0, width_m: 2.2, height_m: 2.8, rooms: 3}
survey:
  path_m: [[1.0, 1.1], [12.9, 1.1], [12.9, 7.0]]
  camera_height_m: 1.6
  spacing_m: 0.5
  resolution: [2048, 1024]
  surveyor: true
assets:
  - {class: fire_extinguisher, position_m: [3.0, 0.1, 0.7], facing_deg: 90}
  - {class: fire_extinguisher, position_m: [3.5, 0.1, 0.7], facing_deg: 90}
  - {class: fire_exit_sign, position_m: [6.0, 0.1, 2.3], facing_deg: 90}
  - {class: smoke_detector, position_m: [4.0, 1.1, 2.7]}
  - {class: smoke_detector, position_m: [10.0, 1.1, 2.7]}
  - {class: fire_call_point, position_m: [8.0, 2.1, 1.4], facing_deg: -90}
  - {class: fire_door_sign, position_m: [5.5, 2.1, 1.7], facing_deg: -90}
  - {class: emergency_door_release, position_m: [9.0, 0.1, 1.2], facing_deg: 90}
  - {class: fire_hose_reel, position_m: [13.9, 4.0, 1.2], facing_deg: 180}
  - {class: sprinkler, position_m: [12.9, 3.0, 2.7]}
  - {class: fire_alarm, position_m: [11.8, 5.0, 2.3], facing_deg: 0}
  - {class: emergency_light, position_m: [12.9, 6.0, 2.7], facing_deg: 90}
seed: 1
