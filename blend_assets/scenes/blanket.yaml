# The paper's blanket scenario: a person lying on a bed, a blanket over the lower body (Blender
# cloth, baked), the robot beside the bed. The LiDAR plane (0.18 m) meets the bed frame and the
# blanket hanging over the edge: the leg detector must find no legs.
name: blanket
seed: 0
human:
  pose: lying/supine
  phenotype: paper
  support: bed
  position: [0.0, 0.0]
  yaw_deg: 0.0
bed:
  height: 0.5
blanket:
  enabled: true
  cover: lower_body
  size: [1.7, 1.3]
views:
  - {name: bedside, azimuth_deg: 90.0, height_m: 1.25, distance_m: 0.75, look_at: Spine}
  - {name: bedside_feet, azimuth_deg: 65.0, height_m: 1.25, distance_m: 0.8, look_at: Pelvis}
robot:
  enabled: true
render:
  engine: cycles
  samples: 16
  denoise: true
