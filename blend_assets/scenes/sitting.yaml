# A person sitting on a chair (seat height fitted so the feet rest on the floor).
name: sitting
seed: 0
human:
  pose: sitting/upright
  phenotype: paper
  support: chair
  position: [0.0, 0.0]
  yaw_deg: 0.0
chair:
  seat_height: auto
views:
  - {name: front, azimuth_deg: 0.0, height_m: 1.0, distance_m: 0.7, look_at: Spine}
  - {name: front_right, azimuth_deg: -45.0, height_m: 1.2, distance_m: 0.7, look_at: Pelvis}
robot:
  enabled: true
render:
  engine: cycles
  samples: 16
  denoise: true
