# Which library poses an estimator or a prior may be trained on, and which are held out for testing.
#
# test: the poses the robot suite (8 standing + 8 sitting) and the blanket suite (4 lying) evaluate on
#       (pipeline/evaluation/cases.py checks that its lists lie in here); no training draws from them.
# Every other library pose is a training pose (pipeline.body.pose_library.training_poses()).
#
# The occlusion suite draws its random poses around the test poses only (human.pose: random-test).
test:
  - standing/neutral
  - standing/arms_raised
  - standing/reaching_forward
  - standing/hand_on_hip
  - standing/leaning_forward
  - standing/leaning_side
  - standing/arms_crossed
  - standing/waving
  - sitting/upright
  - sitting/leaning_forward
  - sitting/legs_crossed
  - sitting/hands_on_knees
  - sitting/reaching_down
  - sitting/leaning_back
  - sitting/arms_crossed
  - sitting/one_hand_raised
  - lying/supine
  - lying/one_knee_up
  - lying/arms_on_chest
  - lying/knees_up
