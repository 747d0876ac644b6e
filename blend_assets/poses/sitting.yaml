# Sitting poses (body frame, degrees; see blend_assets/joint_limits.yaml for what each axis means).
group: sitting
support: seat
poses:
  upright:
    description: "sitting upright, hands resting on the thighs"
    joints:
      shoulder.L:  [-3.3, 36.3, -6.6]
      shoulder.R:  [-3.3, -36.3, 6.6]
      elbow.L:     [-12.3, 2.8, -25.2]
      elbow.R:     [-12.3, -2.8, 25.2]
      hip.L:       [-90, 0, 4]
      hip.R:       [-90, 0, -4]
      knee.L:      [90, 0, 0]
      knee.R:      [90, 0, 0]
  leaning_forward:
    description: "trunk leaning forwards, forearms resting on the thighs"
    joints:
      spine_lower: [18, 0, 0]
      spine_mid:   [14, 0, 0]
      spine_upper: [8, 0, 0]
      neck:        [-15, 0, 0]
      shoulder.L:  [-57.3, 40.6, -24.2]
      shoulder.R:  [-57.3, -40.6, 24.2]
      elbow.L:     [-23.8, 13.4, -53.6]
      elbow.R:     [-23.8, -13.4, 53.6]
      hip.L:       [-90, 0, 4]
      hip.R:       [-90, 0, -4]
      knee.L:      [90, 0, 0]
      knee.R:      [90, 0, 0]
  legs_crossed:
    description: "left leg crossed over the right knee, hands in the lap"
    joints:
      shoulder.L:  [-4.7, 43.5, -14.4]
      shoulder.R:  [-4, -41.9, 13.3]
      elbow.L:     [-10.2, 6.4, -33.5]
      elbow.R:     [-7.9, -5.9, 29.2]
      hip.L:       [-110, 0, -18]
      hip.R:       [-90, 0, -4]
      knee.L:      [100, 0, 0]
      knee.R:      [90, 0, 0]
      ankle.L:     [15, 0, 0]
  hands_on_knees:
    description: "sitting upright, hands on the knees"
    joints:
      shoulder.L:  [-66.3, 48, -20.6]
      shoulder.R:  [-66.3, -48, 20.6]
      elbow.L:     [35, -3.5, 15.8]
      elbow.R:     [35, 3.5, -15.8]
      hip.L:       [-90, 0, 4]
      hip.R:       [-90, 0, -4]
      knee.L:      [90, 0, 0]
      knee.R:      [90, 0, 0]
  reaching_down:
    description: "bending to the right, right hand reaching down beside the chair"
    joints:
      spine_lower: [10, -12, 0]
      spine_mid:   [10, -12, 0]
      spine_upper: [8, -8, 0]
      neck:        [0, 5, 0]
      shoulder.L:  [-3.3, 36.3, -6.6]
      shoulder.R:  [-10, -10, 0]
      elbow.L:     [-12.3, 2.8, -25.2]
      elbow.R:     [23.5, 2.8, -21.1]
      hip.L:       [-90, 0, 4]
      hip.R:       [-90, 0, -4]
      knee.L:      [90, 0, 0]
      knee.R:      [90, 0, 0]
  leaning_back:
    description: "leaning back against the backrest, legs stretched forwards, hands in the lap"
    joints:
      spine_lower: [-8, 0, 0]
      spine_mid:   [-6, 0, 0]
      spine_upper: [-4, 0, 0]
      neck:        [10, 0, 0]
      shoulder.L:  [-11.1, 47.6, -15.5]
      shoulder.R:  [-11.1, -47.6, 15.5]
      elbow.L:     [8.3, 7.7, -1.8]
      elbow.R:     [8.3, -7.7, 1.8]
      hip.L:       [-80, 0, 5]
      hip.R:       [-80, 0, -5]
      knee.L:      [55, 0, 0]
      knee.R:      [55, 0, 0]
      ankle.L:     [10, 0, 0]
      ankle.R:     [10, 0, 0]
  arms_crossed:
    description: "sitting upright, arms folded across the chest"
    joints:
      shoulder.L:  [-14.5, 20.9, -50.7]
      shoulder.R:  [-16, -19.6, 55.9]
      elbow.L:     [-22.5, 4.8, -41.9]
      elbow.R:     [-13.7, -12, 21.6]
      hip.L:       [-90, 0, 4]
      hip.R:       [-90, 0, -4]
      knee.L:      [90, 0, 0]
      knee.R:      [90, 0, 0]
  one_hand_raised:
    description: "sitting upright, right hand raised overhead, left hand on the thigh"
    joints:
      clavicle.R:  [0, 12, 0]
      shoulder.L:  [-3.3, 36.3, -6.6]
      shoulder.R:  [0, 125, 0]
      elbow.L:     [-12.3, 2.8, -25.2]
      elbow.R:     [20, 1.8, -17.9]
      hip.L:       [-90, 0, 4]
      hip.R:       [-90, 0, -4]
      knee.L:      [90, 0, 0]
      knee.R:      [90, 0, 0]
  typing:
    description: "sitting upright, forearms forwards as on a desk"
    joints:
      shoulder.L:  [-15, 30, -10]
      shoulder.R:  [-15, -30, 10]
      elbow.L:     [-36.7, -13.7, -32.2]
      elbow.R:     [-36.7, 13.7, 32.2]
      hip.L:       [-90, 0, 4]
      hip.R:       [-90, 0, -4]
      knee.L:      [90, 0, 0]
      knee.R:      [90, 0, 0]
  rising:
    description: "sit-to-stand: trunk pitched forwards over the feet, arms reaching forwards for support"
    joints:
      spine_lower: [22, 0, 0]
      spine_mid:   [14, 0, 0]
      spine_upper: [8, 0, 0]
      neck:        [-22, 0, 0]
      shoulder.L:  [-55, 30, -10]
      shoulder.R:  [-55, -30, 10]
      elbow.L:     [20, -1.8, 17.9]
      elbow.R:     [20, 1.8, -17.9]
      hip.L:       [-100, 0, 4]
      hip.R:       [-100, 0, -4]
      knee.L:      [95, 0, 0]
      knee.R:      [95, 0, 0]
