# case-two-plain-floor: case-two with plain painted walls over a textured floor, in the real look (tools/make_reference_scenes.py)
name: case-two-plain-floor
building:
  generate:
    kind: corridor-loop
    length_m: 52.0
    depth_m: 31.812
    width_m: 2.5
    height_m: 3.0
    rooms: 10
survey:
  path_m:
  - - 1.25
    - 1.25
  - - 50.75
    - 1.25
  - - 50.75
    - 30.562
  - - 1.25
    - 30.562
  - - 1.25
    - 1.85
  camera_height_m: 1.75
  spacing_m: 0.8
  resolution:
  - 2048
  - 1024
  surveyor: true
assets:
- class: fire_extinguisher
  position_m:
  - 43.964
  - 0.05
  - 0.7
  facing_deg: 90.0
- class: fire_extinguisher
  position_m:
  - 44.464
  - 0.05
  - 0.7
  facing_deg: 90.0
- class: fire_extinguisher
  position_m:
  - 39.396
  - 31.762
  - 0.7
  facing_deg: -90.0
- class: fire_extinguisher
  position_m:
  - 39.896
  - 31.762
  - 0.7
  facing_deg: -90.0
- class: fire_extinguisher
  position_m:
  - 0.05
  - 18.842
  - 0.7
  facing_deg: 0.0
- class: fire_extinguisher
  position_m:
  - 0.05
  - 19.342
  - 0.7
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 7.475
  - 2.45
  - 2.257
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 15.138
  - 0.05
  - 2.301
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 25.865
  - 2.45
  - 2.317
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 33.773
  - 0.05
  - 2.291
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 42.196
  - 2.45
  - 2.335
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 47.349
  - 0.05
  - 2.302
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 49.55
  - 7.572
  - 2.33
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 51.95
  - 16.279
  - 2.307
  facing_deg: 180.0
- class: fire_exit_sign
  position_m:
  - 49.55
  - 22.4
  - 2.309
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 49.514
  - 31.762
  - 2.291
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 41.656
  - 29.362
  - 2.261
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 33.65
  - 31.762
  - 2.32
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 22.701
  - 29.362
  - 2.336
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 15.812
  - 31.762
  - 2.323
  facing_deg: -90.0
- class: fire_exit_sign
  position_m:
  - 8.674
  - 29.362
  - 2.292
  facing_deg: 90.0
- class: fire_exit_sign
  position_m:
  - 0.05
  - 29.273
  - 2.259
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 2.45
  - 18.472
  - 2.269
  facing_deg: 180.0
- class: fire_exit_sign
  position_m:
  - 0.05
  - 12.215
  - 2.305
  facing_deg: 0.0
- class: fire_exit_sign
  position_m:
  - 2.45
  - 4.587
  - 2.316
  facing_deg: 180.0
- class: fire_alarm
  position_m:
  - 16.535
  - 2.45
  - 2.172
  facing_deg: -90.0
- class: fire_alarm
  position_m:
  - 50.122
  - 0.05
  - 2.219
  facing_deg: 90.0
- class: fire_alarm
  position_m:
  - 49.55
  - 20.125
  - 2.22
  facing_deg: 0.0
- class: fire_alarm
  position_m:
  - 38.966
  - 31.762
  - 2.245
  facing_deg: -90.0
- class: fire_alarm
  position_m:
  - 12.873
  - 29.362
  - 2.243
  facing_deg: 90.0
- class: fire_alarm
  position_m:
  - 0.05
  - 24.283
  - 2.199
  facing_deg: 0.0
- class: fire_alarm
  position_m:
  - 2.45
  - 2.73
  - 2.235
  facing_deg: 180.0
- class: emergency_light
  position_m:
  - 14.678
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 23.723
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 37.301
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 49.623
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 50.75
  - 10.924
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 50.75
  - 23.255
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 48.09
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 35.899
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 22.748
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 8.587
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 1.25
  - 25.979
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 1.25
  - 12.586
  - 2.9
  facing_deg: 0.0
- class: emergency_light
  position_m:
  - 1.25
  - 3.485
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 6.938
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 12.723
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 17.849
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 26.243
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 30.285
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 37.316
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 43.29
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 49.498
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 50.75
  - 5.256
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 50.75
  - 11.565
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 50.75
  - 15.668
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 50.75
  - 22.677
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 50.75
  - 27.599
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 48.698
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 41.25
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 35.407
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 29.489
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 25.336
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 16.844
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 11.884
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 6.401
  - 30.562
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.25
  - 29.304
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.25
  - 25.725
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.25
  - 19.188
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.25
  - 13.688
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.25
  - 7.167
  - 2.9
  facing_deg: 0.0
- class: smoke_detector
  position_m:
  - 1.776
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: fire_hose_reel
  position_m:
  - 32.467
  - 2.45
  - 1.2
  facing_deg: -90.0
- class: fire_hose_reel
  position_m:
  - 51.95
  - 12.141
  - 1.19
  facing_deg: 180.0
- class: fire_hose_reel
  position_m:
  - 48.92
  - 29.362
  - 1.188
  facing_deg: 90.0
- class: fire_hose_reel
  position_m:
  - 28.979
  - 31.762
  - 1.25
  facing_deg: -90.0
- class: fire_hose_reel
  position_m:
  - 0.05
  - 30.169
  - 1.205
  facing_deg: 0.0
- class: fire_hose_reel
  position_m:
  - 0.05
  - 16.433
  - 1.216
  facing_deg: 0.0
- class: fire_hose_reel
  position_m:
  - 10.514
  - 2.45
  - 1.196
  facing_deg: -90.0
- class: piping_system
  position_m:
  - 21.653
  - 1.25
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 5.566
  - 1.329
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 10.779
  - 1.072
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 14.648
  - 1.317
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 19.108
  - 1.527
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 21.585
  - 1.1
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 25.797
  - 1.027
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 29.693
  - 1.464
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 34.015
  - 0.982
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 36.915
  - 1.394
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 42.32
  - 1.485
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 46.125
  - 1.031
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 48.802
  - 1.259
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 51.035
  - 3.55
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 50.54
  - 6.748
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 50.951
  - 10.863
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 50.853
  - 14.342
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 50.493
  - 19.231
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 50.552
  - 22.947
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 51.004
  - 25.788
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 50.489
  - 29.969
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 47.165
  - 30.476
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 44.408
  - 30.283
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 39.822
  - 30.417
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 35.492
  - 30.39
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 32.542
  - 30.736
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 27.964
  - 30.31
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 24.185
  - 30.329
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 20.803
  - 30.587
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 15.596
  - 30.382
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 13.052
  - 30.574
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 7.657
  - 30.294
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 4.709
  - 30.374
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.156
  - 30.923
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.381
  - 27.256
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.447
  - 22.084
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.064
  - 17.871
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.254
  - 15.53
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.463
  - 10.732
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.27
  - 7.951
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.425
  - 3.321
  - 2.9
  facing_deg: 0.0
- class: sprinkler
  position_m:
  - 1.862
  - 1.461
  - 2.9
  facing_deg: 0.0
- class: fire_call_point
  position_m:
  - 49.55
  - 6.707
  - 1.354
  facing_deg: 0.0
- class: fire_call_point
  position_m:
  - 44.835
  - 31.762
  - 1.445
  facing_deg: -90.0
- class: fire_call_point
  position_m:
  - 18.991
  - 29.362
  - 1.355
  facing_deg: 90.0
- class: fire_call_point
  position_m:
  - 0.05
  - 26.811
  - 1.39
  facing_deg: 0.0
- class: fire_call_point
  position_m:
  - 8.644
  - 2.45
  - 1.358
  facing_deg: -90.0
- class: fire_call_point
  position_m:
  - 37.521
  - 0.05
  - 1.388
  facing_deg: 90.0
- class: emergency_door_release
  position_m:
  - 49.55
  - 6.238
  - 1.206
  facing_deg: 0.0
- class: emergency_door_release
  position_m:
  - 51.95
  - 28.501
  - 1.157
  facing_deg: 180.0
- class: emergency_door_release
  position_m:
  - 32.381
  - 29.362
  - 1.214
  facing_deg: 90.0
- class: emergency_door_release
  position_m:
  - 7.417
  - 31.762
  - 1.154
  facing_deg: -90.0
- class: emergency_door_release
  position_m:
  - 2.45
  - 12.571
  - 1.206
  facing_deg: 180.0
- class: emergency_door_release
  position_m:
  - 11.566
  - 0.05
  - 1.173
  facing_deg: 90.0
- class: emergency_door_release
  position_m:
  - 28.802
  - 2.45
  - 1.155
  facing_deg: -90.0
distractors:
- kind: room_sign
  position_m:
  - 16.811
  - 2.45
  - 1.5
  facing_deg: -90.0
- kind: poster
  position_m:
  - 31.482
  - 0.05
  - 1.5
  facing_deg: 90.0
- kind: light_switch
  position_m:
  - 45.601
  - 2.45
  - 1.5
  facing_deg: -90.0
- kind: ceiling_light
  position_m:
  - 50.75
  - 17.167
  - 2.9
- kind: toilet_sign
  position_m:
  - 49.55
  - 28.854
  - 1.5
  facing_deg: 0.0
- kind: room_sign
  position_m:
  - 33.787
  - 31.762
  - 1.5
  facing_deg: -90.0
- kind: poster
  position_m:
  - 19.624
  - 29.362
  - 1.5
  facing_deg: 90.0
- kind: light_switch
  position_m:
  - 0.05
  - 30.719
  - 1.5
  facing_deg: 0.0
- kind: ceiling_light
  position_m:
  - 1.25
  - 18.532
  - 2.9
- kind: toilet_sign
  position_m:
  - 0.05
  - 3.794
  - 1.5
  facing_deg: 0.0
seed: 22
render:
  look: real
  wall_texture: 0.0
  floor_texture: 1.0
