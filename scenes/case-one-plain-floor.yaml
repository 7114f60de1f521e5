# case-one-plain-floor: case-one with plain painted walls over a textured floor, in the real look (tools/make_reference_scenes.py)
name: case-one-plain-floor
building:
  generate:
    kind: corridor-loop
    length_m: 24.0
    depth_m: 11.48
    width_m: 2.2
    height_m: 2.8
    rooms: 6
survey:
  path_m:
  - - 1.1
    - 1.1
  - - 22.9
    - 1.1
  - - 22.9
    - 10.38
  - - 1.1
    - 10.38
  - - 1.1
    - 1.7000000000000002
  camera_height_m: 1.6
  spacing_m: 0.5
  resolution:
  - 2048
  - 1024
  surveyor: true
assets:
- class: fire_extinguisher
  position_m:
  - 15.526
  - 0.05
  - 0.7
  facing_deg: 90.0
- class: fire_extinguisher
  position_m:
  - 16.026
  - 0.05
  - 0.7
  facing_deg: 90.0
- class: fire_extinguisher
  position_m:
  - 15.245
  - 11.43
  - 0.7
  facing_deg: -90.0
- class: fire_extinguisher
  position_m:
  - 15.745
  - 11.43
  - 0.7
  facing_deg: -90.0
- class: fire_extinguisher
  position_m:
  - 0.05
  - 2.505
  - 0.7
  facing_deg: 0.0
- class: fire_extinguisher
  position_m:
  - 0.05
  - 3.005
  - 0.7
  facing_deg: 0.0
- class: emergency_door_release
  position_m:
  - 8.456
  - 2.15
  - 1.163
  facing_deg: -90.0
- class: emergency_door_release
  position_m:
  - 23.95
  - 3.158
  - 1.245
  facing_deg: 180.0
- class: emergency_door_release
  position_m:
  - 8.285
  - 9.33
  - 1.212
  facing_deg: 90.0
- class: emergency_door_release
  position_m:
  - 0.05
  - 8.947
  - 1.187
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 9.338
  - 2.15
  - 2.332
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 19.259
  - 0.05
  - 2.305
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 21.85
  - 4.295
  - 2.348
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 20.996
  - 11.43
  - 2.27
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 8.775
  - 9.33
  - 2.305
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 0.05
  - 9.975
  - 2.298
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 0.05
  - 1.481
  - 2.285
  facing_deg: 0.0
- class: fire_door_sign
  position_m:
  - 9.234
  - 2.15
  - 1.593
  facing_deg: -90.0
- class: fire_door_sign
  position_m:
  - 15.13
  - 0.05
  - 1.565
  facing_deg: 90.0
- class: fire_door_sign
  position_m:
  - 23.95
  - 1.936
  - 1.617
  facing_deg: 180.0
- class: fire_door_sign
  position_m:
  - 23.95
  - 9.343
  - 1.57
  facing_deg: 180.0
- class: fire_door_sign
  position_m:
  - 20.012
  - 9.33
  - 1.64
  facing_deg: 90.0
- class: fire_door_sign
  position_m:
  - 11.626
  - 11.43
  - 1.572
  facing_deg: -90.0
- class: fire_door_sign
  position_m:
  - 5.133
  - 9.33
  - 1.553
  facing_deg: 90.0
- class: fire_door_sign
  position_m:
  - 0.05
  - 8.536
  - 1.57
  facing_deg: 0.0
- class: fire_door_sign
  position_m:
  - 3.153
  - 2.15
  - 1.585
  facing_deg: -90.0
- class: smoke_detector
  position_m:
  - 8.906
  - 1.1
  - 2.6999999999999997
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 18.74
  - 1.1
  - 2.6999999999999997
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 22.9
  - 3.568
  - 2.6999999999999997
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 22.9
  - 10.193
  - 2.6999999999999997
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 16.918
  - 10.38
  - 2.6999999999999997
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 8.271
  - 10.38
  - 2.6999999999999997
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.1
  - 6.705
  - 2.6999999999999997
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.1
  - 0.801
  - 2.6999999999999997
  facing_deg: 0.0
- class: fire_call_point
  position_m:
  - 21.85
  - 4.959
  - 1.409
  facing_deg: 0.0
- class: fire_call_point
  position_m:
  - 17.917
  - 11.43
  - 1.381
  facing_deg: -90.0
- class: fire_call_point
  position_m:
  - 1.943
  - 11.43
  - 1.382
  facing_deg: -90.0
- class: fire_call_point
  position_m:
  - 12.468
  - 0.05
  - 1.359
  facing_deg: 90.0
distractors:
- kind: room_sign
  position_m:
  - 6.199
  - 2.15
  - 1.5
  facing_deg: -90.0
- kind: poster
  position_m:
  - 12.177
  - 0.05
  - 1.5
  facing_deg: 90.0
- kind: light_switch
  position_m:
  - 21.263
  - 2.15
  - 1.5
  facing_deg: -90.0
- kind: ceiling_light
  position_m:
  - 22.9
  - 4.115
  - 2.6999999999999997
- kind: toilet_sign
  position_m:
  - 23.95
  - 9.477
  - 1.5
  facing_deg: 180.0
- kind: room_sign
  position_m:
  - 15.972
  - 11.43
  - 1.5
  facing_deg: -90.0
- kind: poster
  position_m:
  - 11.27
  - 9.33
  - 1.5
  facing_deg: 90.0
- kind: light_switch
  position_m:
  - 5.246
  - 11.43
  - 1.5
  facing_deg: -90.0
- kind: ceiling_light
  position_m:
  - 1.1
  - 6.938
  - 2.6999999999999997
- kind: toilet_sign
  position_m:
  - 2.078
  - 0.05
  - 1.5
  facing_deg: 90.0
seed: 11
render:
  look: real
  wall_texture: 0.0
  floor_texture: 1.0
