# FZK-Haus (KIT, IFC4; ../shared/data/ifc, see its README), fzk-haus-survey.yaml's walk and assets rendered at a
# camera height of 1.6 m, and the survey told 1.5 m (a surveyor's guess): the reconstruction 6 % too small, which
# the automatic alignment has to find. End to end on a real model:
#   firebim eval --scenes scenes/shared/fzk-haus-survey-guess.yaml --auto-align --in-process
# Needs ../shared, so not bundled.
name: fzk-haus-survey-guess
building:
  ifc: ../../../shared/data/ifc/AC20-FZK-Haus.ifc
  storey: Erdgeschoss
survey:
  path_m: [[1.5, 1.5], [3.0, 2.5], [4.6, 3.3], [5.66, 4.9], [5.66, 7.6], [5.66, 4.9], [2.05, 4.9], [2.05, 7.9],
           [2.05, 4.9], [8.0, 5.0], [9.6, 7.0], [8.0, 5.0], [6.8, 4.7], [6.4, 3.4], [8.5, 2.4], [10.5, 1.6]]
  camera_height_m: 1.6
  stated_camera_height_m: 1.5
  spacing_m: 0.7
  resolution: [2048, 1024]
  surveyor: true
render: {look: real, wall_texture: 0.4}
assets:
  - {class: smoke_detector, position_m: [1.6, 4.9, 2.4]}
  - {class: smoke_detector, position_m: [6.4, 4.9, 2.4]}
  - {class: smoke_detector, position_m: [2.0, 7.9, 2.4]}
  - {class: smoke_detector, position_m: [9.8, 7.2, 2.4]}
  - {class: smoke_detector, position_m: [8.6, 2.2, 4.3]}   # the living room is open to the roof
  - {class: fire_extinguisher, position_m: [3.4, 5.75, 0.7], facing_deg: -90}
  - {class: fire_extinguisher, position_m: [11.6, 3.6, 0.7], facing_deg: 180}
  - {class: fire_blanket, position_m: [1.5, 4.0, 1.4], facing_deg: -90}
  - {class: fire_exit_sign, position_m: [0.4, 5.0, 2.25], facing_deg: 0}
  - {class: emergency_light, position_m: [4.2, 4.9, 2.45], facing_deg: 0}
seed: 24
