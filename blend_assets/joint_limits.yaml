# Anatomical limits of the 19 posable joints (pipeline/body/skeleton.py POSE_JOINTS), in DEGREES.
#
# Each joint has Euler angles (x, y, z), R = Rz(z) @ Ry(y) @ Rx(x) (pipeline/rotations.py), in
# Anny's "local-ref" axes: the body-frame axes as they are when the parents are at rest, about the
# joint's head. Body frame: +X = the person's left, +Y = backwards (out of the back), +Z = up.
# The zero pose is Anny's rest A-pose: arms down and ~42 deg out to the side, elbows already
# flexed ~40 deg (forearms point down-forward), legs straight. All limits are deltas from it.
#
# Right-hand rule about each axis, so for a segment that points DOWN (arms, legs):
#   x+ swings it backwards, y+ swings it towards the person's right, z+ turns its front to the left;
# for a segment that points UP (spine, neck, head):
#   x+ bends it forwards, y+ bends it to the person's left, z+ turns it to the left.
# Mirror rule (left <-> right): (x, y, z) -> (x, -y, -z), so x limits are equal on both sides and
# the y and z intervals of .R are the negated, swapped ones of .L.
#
# These are a per-axis box: they bound each angle on its own, they do not model the coupling
# between axes (e.g. the body in the way of an adducted arm).
units: degrees
joints:
  # Spine, three segments (lumbar, lower and upper thoracic), summing to ~90 flexion, ~40 extension,
  # ~40 side bend and ~45 twist each way.
  spine_lower:          # spine05
    x: [-15, 35]        # + flexion (bend forwards), - extension
    y: [-15, 15]        # + side bend to the left
    z: [-10, 10]        # + twist (shoulders turn) to the left
  spine_mid:            # spine03
    x: [-15, 30]        # + flexion
    y: [-15, 15]        # + side bend to the left
    z: [-15, 15]        # + twist to the left
  spine_upper:          # spine01
    x: [-10, 25]        # + flexion
    y: [-12, 12]        # + side bend to the left
    z: [-20, 20]        # + twist to the left
  neck:                 # neck01; neck + head: ~65 flexion, ~55 extension, ~75 rotation, ~45 side bend
    x: [-30, 40]        # + flexion (chin down), - extension
    y: [-25, 25]        # + tilt to the left
    z: [-35, 35]        # + turn to the left
  head:                 # head (atlanto-occipital)
    x: [-25, 25]        # + nod down
    y: [-20, 20]        # + tilt to the left
    z: [-40, 40]        # + turn to the left
  # Shoulder girdle.
  clavicle.L:
    x: [-10, 10]        # twist about the clavicle's own (left-right) axis
    y: [-30, 10]        # - elevation (shrug), + depression
    z: [-20, 20]        # + retraction (shoulder back), - protraction
  clavicle.R:
    x: [-10, 10]
    y: [-10, 30]        # + elevation, - depression
    z: [-20, 20]        # - retraction, + protraction
  # Shoulders (gleno-humeral), from the A-pose (upper arm ~42 deg abducted).
  shoulder.L:           # upperarm01.L
    x: [-170, 60]       # - flexion (arm forwards / up in front), + extension (arm backwards)
    y: [-135, 50]       # - abduction (raise sideways; -138 = straight up), + adduction (+42 = vertical)
    z: [-110, 70]       # - swing forwards / across the chest (horizontal adduction), + backwards
  shoulder.R:           # upperarm01.R
    x: [-170, 60]       # - flexion, + extension
    y: [-50, 135]       # + abduction, - adduction
    z: [-70, 110]       # + swing forwards / across the chest, - backwards
  # Elbows: the hinge axis of the A-pose arm is ~(0.74, 0.05, 0.67) (between x and z), so pure
  # flexion moves x, y and z together; anatomical flexion F (0 = straight) is about
  #   elbow.L ~ (31, -5, 27) at F=0, (1, 0, 1) at F=40 (rest), (-34, -12, -30) at F=90, (-62, -38, -52) at F=140.
  # The box holds flexion 0..~145 with up to ~25 deg of forearm pronation/supination.
  elbow.L:              # lowerarm01.L
    x: [-75, 35]        # - flexion, + extension (0 is ~40 flexed; +31 straightens the arm)
    y: [-65, 20]        # hinge / twist component
    z: [-70, 35]        # - flexion component
  elbow.R:              # lowerarm01.R
    x: [-75, 35]        # - flexion, + extension
    y: [-20, 65]
    z: [-35, 70]        # + flexion component
  wrist.L:
    x: [-70, 70]        # flexion / extension of the hand (+ moves the fingers backwards)
    y: [-40, 40]        # radial / ulnar deviation
    z: [-40, 40]        # deviation / twist
  wrist.R:
    x: [-70, 70]
    y: [-40, 40]
    z: [-40, 40]
  # Hips (leg points down at rest). Once flexed 90 deg (sitting), y is the thigh's axial
  # rotation and z swings the knee sideways (knees apart/together).
  hip.L:                # upperleg01.L
    x: [-125, 30]       # - flexion (thigh forwards/up; -90 = thigh horizontal), + extension
    y: [-45, 30]        # - abduction (leg out to the left), + adduction (across to the right)
    z: [-40, 45]        # + external rotation (toes turn out), - internal
  hip.R:                # upperleg01.R
    x: [-125, 30]       # - flexion, + extension
    y: [-30, 45]        # + abduction, - adduction
    z: [-45, 40]        # - external rotation, + internal
  # Knees: hinge about x (the leg is almost straight at rest, ~9 deg flexed at the bone heads).
  knee.L:               # lowerleg01.L
    x: [-5, 150]        # + flexion (shin backwards; +90 with hip -90 = shin vertical), - hyperextension
    y: [-5, 5]          # varus / valgus, tiny
    z: [-20, 20]        # tibial rotation
  knee.R:
    x: [-5, 150]
    y: [-5, 5]
    z: [-20, 20]
  # Ankles (foot points forwards).
  ankle.L:              # foot.L
    x: [-25, 50]        # + plantarflexion (toes down), - dorsiflexion (toes up)
    y: [-15, 30]        # + inversion (sole turns inwards), - eversion
    z: [-20, 25]        # + abduction (toes turn out to the left), - adduction
  ankle.R:              # foot.R
    x: [-25, 50]
    y: [-30, 15]        # - inversion, + eversion
    z: [-25, 20]        # - abduction (toes out to the right), + adduction
