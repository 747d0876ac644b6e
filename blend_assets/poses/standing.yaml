# Standing poses (body frame, degrees; see blend_assets/joint_limits.yaml for what each axis means).
group: standing
support: floor
poses:
  neutral:
    description: "arms relaxed at the sides, legs straight"
    joints:
      shoulder.L:  [0, 34, 0]
      shoulder.R:  [0, -34, 0]
      elbow.L:     [16.3, -1, 14.6]
      elbow.R:     [16.3, 1, -14.6]
  arms_raised:
    description: "both arms raised straight overhead"
    joints:
      clavicle.L:  [0, -15, 0]
      clavicle.R:  [0, 15, 0]
      shoulder.L:  [0, -128, 0]
      shoulder.R:  [0, 128, 0]
      elbow.L:     [25, -3.3, 22.3]
      elbow.R:     [25, 3.3, -22.3]
  reaching_forward:
    description: "right arm reaching forwards at shoulder height, trunk slightly bent"
    joints:
      spine_lower: [6, 0, 3]
      spine_mid:   [6, 0, 3]
      spine_upper: [4, 0, 3]
      clavicle.R:  [0, 0, 10]
      shoulder.L:  [0, 34, 0]
      shoulder.R:  [-85, 0, 40]
      elbow.L:     [16.3, -1, 14.6]
      elbow.R:     [27.1, 4, -24.2]
  hand_on_hip:
    description: "left hand on the hip, elbow out; right arm relaxed"
    joints:
      shoulder.L:  [32.1, 5.5, 22.5]
      shoulder.R:  [0, -34, 0]
      elbow.L:     [-6.9, 19.5, -51.7]
      elbow.R:     [16.3, 1, -14.6]
  leaning_forward:
    description: "trunk bent forwards ~35 deg, arms hanging"
    joints:
      spine_lower: [14, 0, 0]
      spine_mid:   [12, 0, 0]
      spine_upper: [9, 0, 0]
      neck:        [-12, 0, 0]
      shoulder.L:  [-25, 30, 0]
      shoulder.R:  [-25, -30, 0]
      elbow.L:     [20, -1.8, 17.9]
      elbow.R:     [20, 1.8, -17.9]
  leaning_side:
    description: "trunk bent to the left, left arm hanging, right hand on the hip"
    joints:
      spine_lower: [0, 12, 0]
      spine_mid:   [0, 12, 0]
      spine_upper: [0, 8, 0]
      neck:        [0, -10, 0]
      shoulder.L:  [0, 20, 0]
      shoulder.R:  [32.1, -5.5, -22.5]
      elbow.L:     [20, -1.8, 17.9]
      elbow.R:     [-6.9, -19.5, 51.7]
  bending:
    description: "bent over at the waist reaching down, knees slightly bent"
    joints:
      spine_lower: [30, 0, 0]
      spine_mid:   [25, 0, 0]
      spine_upper: [20, 0, 0]
      neck:        [-20, 0, 0]
      shoulder.L:  [-60, 25, 0]
      shoulder.R:  [-60, -25, 0]
      elbow.L:     [23.5, -2.8, 21.1]
      elbow.R:     [23.5, 2.8, -21.1]
      hip.L:       [-20, 0, 0]
      hip.R:       [-20, 0, 0]
      knee.L:      [25, 0, 0]
      knee.R:      [25, 0, 0]
      ankle.L:     [-5, 0, 0]
      ankle.R:     [-5, 0, 0]
  crouching:
    description: "deep crouch, feet flat, forearms resting on the knees"
    joints:
      spine_lower: [25, 0, 0]
      spine_mid:   [20, 0, 0]
      spine_upper: [15, 0, 0]
      neck:        [-25, 0, 0]
      head:        [-10, 0, 0]
      shoulder.L:  [-70, 20, -20]
      shoulder.R:  [-70, -20, 20]
      elbow.L:     [8.9, -0, 8]
      elbow.R:     [8.9, 0, -8]
      hip.L:       [-110, -10, 5]
      hip.R:       [-110, 10, -5]
      knee.L:      [130, 0, 0]
      knee.R:      [130, 0, 0]
      ankle.L:     [-20, 0, 0]
      ankle.R:     [-20, 0, 0]
  arms_crossed:
    description: "arms folded across the chest"
    joints:
      shoulder.L:  [-14.5, 20.9, -50.7]
      shoulder.R:  [-16, -19.6, 55.9]
      elbow.L:     [-22.5, 4.8, -41.9]
      elbow.R:     [-13.7, -12, 21.6]
  waving:
    description: "right hand raised beside the head, waving; left arm relaxed"
    joints:
      shoulder.L:  [0, 34, 0]
      shoulder.R:  [-41.8, 50.7, -22.6]
      elbow.L:     [16.3, -1, 14.6]
      elbow.R:     [-74.8, -7, -13.2]
  phone_call:
    description: "left hand held at the left ear, right arm relaxed"
    joints:
      shoulder.L:  [-52.5, -1.9, -36.2]
      shoulder.R:  [0, -34, 0]
      elbow.L:     [-69.5, -42.3, -60.5]
      elbow.R:     [16.3, 1, -14.6]
  looking_over_shoulder:
    description: "trunk and head turned to the left, arms relaxed"
    joints:
      spine_lower: [0, 0, 8]
      spine_mid:   [0, 0, 12]
      spine_upper: [0, 0, 15]
      neck:        [0, 0, 25]
      head:        [0, 0, 25]
      shoulder.L:  [0, 34, 0]
      shoulder.R:  [0, -34, 0]
      elbow.L:     [16.3, -1, 14.6]
      elbow.R:     [16.3, 1, -14.6]
