# A person lying on the back on a bed, the robot standing beside the bed.
name: lying
seed: 0
human:
  pose: lying/supine
  phenotype: paper
  support: bed
  position: [0.0, 0.0]
  yaw_deg: 0.0
bed:
  height: 0.5
views:
  - {name: bedside, azimuth_deg: 90.0, height_m: 1.2, distance_m: 0.7, look_at: Spine}
  - {name: bedside_head, azimuth_deg: 115.0, height_m: 1.25, distance_m: 0.8, look_at: Thorax}
robot:
  enabled: true
render:
  engine: cycles
  samples: 16
  denoise: true
