# HSR (Toyota Human Support Robot) description metadata for pipeline.robot.Robot.load("hsr").
# Units: metres and RADIANS (machine-facing file; no degrees here). See docs/robot.md.
# Swap in Toyota's own URDF with `urdf: <path>` (relative to this file); the link and joint names
# below are hsrb_description's standard names.
name: hsr
urdf: hsr.urdf

base:
  link: base_link                  # must be the URDF's root; origin on the floor, base centre
  radius_m: 0.225                  # footprint radius (used by placement as a keep-out disc)
  floor_contact_links: [base_link] # obstacle points with z < 0.005 are ignored for these links

sensors:
  camera:                          # head RGB-D sensor; the link is already the OpenCV optical frame
    link: head_rgbd_sensor_link    # (z forward, x right, y down)
    width: 640
    height: 480
    hfov_rad: 1.047
  lidar:                           # 2D LiDAR, beams in the link's x-y plane (z = 0.1844 m above floor)
    link: base_range_sensor_link
    ignore_links: [base_link]      # the LiDAR sits in a notch of the base: casts ignore base_link
  palm:                            # touch surface; origin = palm centre on the surface
    link: hand_palm_link
    approach_axis: [0, 0, 1]       # palm +z points out of the palm, away from the wrist
  force_torque:
    link: wrist_ft_sensor_frame

# Stow pose while the camera looks: HSR's "go" pose (arm folded beside the torso, hand tucked
# across the front of the column). arm_lift is overridden by the camera IK (eye height).
stow:
  arm_lift_joint: 0.0
  arm_flex_joint: 0.0
  arm_roll_joint: -1.57
  wrist_flex_joint: -1.57
  wrist_roll_joint: 0.0
  head_pan_joint: 0.0
  head_tilt_joint: 0.0

# Derived joints: value = multiplier * value(joint) + offset (also declared in the URDF).
mimic:
  torso_lift_joint: {joint: arm_lift_joint, multiplier: 0.5, offset: 0.0}

ik:
  camera:                          # the camera step moves the base, this lift, pan and tilt
    lift_joint: arm_lift_joint
    pan_joint: head_pan_joint
    tilt_joint: head_tilt_joint
    # arm poses tried in order when the stow pose collides (at a high lift the upright folded arm
    # meets the head): the arm hanging down in front of the base (mostly below the camera's view),
    # then the upper arm tilted forwards (in front of the camera: a last resort).
    arm_poses:
      - {arm_flex_joint: -2.62, arm_roll_joint: 1.57, wrist_flex_joint: 0.0, wrist_roll_joint: 0.0}
      - {arm_flex_joint: -0.6, arm_roll_joint: 1.57, wrist_flex_joint: -1.57, wrist_roll_joint: 0.0}
  touch:                           # default free joints of the touch step (base fixed)
    free_joints: [arm_lift_joint, arm_flex_joint, arm_roll_joint, wrist_flex_joint, wrist_roll_joint]

# Link pairs that are not checked for self-collision (parent-child pairs never are). These
# overlap by construction (the telescoping column and the arm carriage that slides on it, the
# neck bracket on the column top, the wrist joint inside the upper arm's end cap).
self_collision_ignore:
  - [torso_lift_link, arm_lift_link]
  - [head_tilt_link, torso_lift_link]
  - [arm_flex_link, wrist_flex_link]
  - [arm_flex_link, wrist_roll_link]
  - [head_tilt_link, base_link]
