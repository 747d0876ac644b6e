# Test images for tests/pipeline/test_blazepose.py (render: see docs/detectors.md).
# The standing preset in a larger room, so that a 3 m view fits between the person and the wall.
name: blazepose_standing
seed: 0
human:
  pose: standing/neutral
  phenotype: paper
  support: floor
  position: [0.0, 0.0]
  yaw_deg: 0.0
room:
  size: [10.0, 10.0]
views:
  - {name: far, azimuth_deg: 0.0, height_m: 1.2, distance_m: 3.0, look_at: Pelvis}
  - {name: front, azimuth_deg: 0.0, height_m: 1.1, distance_m: 0.7, look_at: Spine}
robot:
  enabled: true
render:
  engine: workbench
