# A person standing on the floor, seen by the HSR head camera from 0.7 m (severe truncation).
name: standing
seed: 0
human:
  pose: standing/neutral
  phenotype: paper          # sampled adult, 163-187 cm, 60-110 kg (the paper's subjects)
  support: floor
  position: [0.0, 0.0]
  yaw_deg: 0.0
views:
  - {name: front, azimuth_deg: 0.0, height_m: 1.1, distance_m: 0.7, look_at: Spine}
  - {name: front_left, azimuth_deg: 45.0, height_m: 1.25, distance_m: 0.7, look_at: Pelvis}
robot:
  enabled: true
render:
  engine: cycles
  samples: 16
  denoise: true
