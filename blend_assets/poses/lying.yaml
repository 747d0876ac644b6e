# Lying poses (body frame, degrees; see blend_assets/joint_limits.yaml for what each axis means).
group: lying
support: mattress
poses:
  supine:
    description: "lying on the back, arms at the sides, legs straight"
    joints:
      shoulder.L:  [5, 34, 0]
      shoulder.R:  [5, -34, 0]
      elbow.L:     [27.1, -4, 24.2]
      elbow.R:     [27.1, 4, -24.2]
      ankle.L:     [20, 0, 5]
      ankle.R:     [20, 0, -5]
  one_knee_up:
    description: "on the back, left knee bent with the foot flat on the mattress"
    joints:
      shoulder.L:  [5, 34, 0]
      shoulder.R:  [5, -34, 0]
      elbow.L:     [27.1, -4, 24.2]
      elbow.R:     [27.1, 4, -24.2]
      hip.L:       [-50, 0, 0]
      knee.L:      [95, 0, 0]
      ankle.L:     [45, 0, 0]
      ankle.R:     [20, 0, -5]
  arms_on_chest:
    description: "on the back, hands resting on the chest"
    joints:
      shoulder.L:  [7.9, 34.6, -29.5]
      shoulder.R:  [11.3, -31, 27.7]
      elbow.L:     [-44.6, -26.3, -52.1]
      elbow.R:     [-37.4, 18, 51.4]
      ankle.L:     [20, 0, 5]
      ankle.R:     [20, 0, -5]
  arms_above_head:
    description: "on the back, both arms stretched above the head"
    joints:
      shoulder.L:  [0, -125, 0]
      shoulder.R:  [0, 125, 0]
      elbow.L:     [28.5, -4.6, 25.4]
      elbow.R:     [28.5, 4.6, -25.4]
      ankle.L:     [20, 0, 5]
      ankle.R:     [20, 0, -5]
  knees_up:
    description: "on the back, both knees bent with the feet on the mattress, hands on the belly"
    joints:
      shoulder.L:  [7.3, 36.1, -23]
      shoulder.R:  [7.3, -36.1, 23]
      elbow.L:     [-19.5, 0.4, -38.2]
      elbow.R:     [-19.5, -0.4, 38.2]
      hip.L:       [-50, 0, 3]
      hip.R:       [-50, 0, -3]
      knee.L:      [95, 0, 0]
      knee.R:      [95, 0, 0]
      ankle.L:     [45, 0, 0]
      ankle.R:     [45, 0, 0]
