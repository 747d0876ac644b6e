"""Locations of the repository's data files, resolved relative to this package (not the cwd)."""
from __future__ import annotations

import pathlib

REPO_ROOT: pathlib.Path = pathlib.Path(__file__).resolve().parents[1]
ASSETS_DIR: pathlib.Path = REPO_ROOT / "blend_assets"
POSES_DIR: pathlib.Path = ASSETS_DIR / "poses"
JOINT_LIMITS_PATH: pathlib.Path = ASSETS_DIR / "joint_limits.yaml"
POSE_SPLIT_PATH: pathlib.Path = ASSETS_DIR / "pose_split.yaml"
