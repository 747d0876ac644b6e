# The paper's standing-aid scenario: a person rising from a chair; the robot's hand follows a
# lifting trajectory in front of the person's right side, so touch can only be placed where that
# trajectory meets the body (assist.*); the camera views may still be chosen.
name: standing-aid
seed: 0
human:
  pose: sitting/rising
  phenotype: paper
  support: chair
  position: [0.0, 0.0]
  yaw_deg: 0.0
chair:
  seat_height: auto
assist:
  enabled: true
  anchor: Pelvis
  start: [-0.12, -0.35, 0.15]
  end: [-0.12, -0.35, 0.45]
  num_waypoints: 9
  approach: [0.0, 1.0, 0.0]
views:
  - {name: side_low, azimuth_deg: -90.0, height_m: 1.0, distance_m: 0.7, look_at: Pelvis}
  - {name: front_high, azimuth_deg: -30.0, height_m: 1.3, distance_m: 0.75, look_at: Thorax}
robot:
  enabled: true
render:
  engine: cycles
  samples: 16
  denoise: true
