"""The held-out split of the pose library: the poses the suites evaluate on are held out, and
training draws none of them."""
from __future__ import annotations

import numpy as np

from pipeline.body.pose_library import held_out_poses, load_pose_library, training_poses
from pipeline.evaluation.cases import LYING_POSES, SITTING_POSES, STANDING_POSES


def test_the_suites_poses_are_held_out_and_training_has_every_group():
    held = set(held_out_poses())
    assert set(STANDING_POSES) | set(SITTING_POSES) | set(LYING_POSES) <= held
    train = training_poses()
    assert not held & set(train)
    assert set(train) | held == set(load_pose_library())
    lib = load_pose_library()
    assert {lib[k].group for k in train} == {"standing", "sitting", "lying"}


def test_train_estimator_draws_no_held_out_pose():
    from studio.train_estimator import default_data_config

    src = default_data_config().poses
    keys = set(src.library())
    assert keys == set(training_poses())
    _, drawn = src.draw(np.random.default_rng(0), "standing", 200)
    assert not set(drawn) & set(held_out_poses())
