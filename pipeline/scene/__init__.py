"""Scenes: specs, resolution, placement, the robot's views, and the simulated world and its sensors (no Blender).

Its public names, by module, are the table below (imported on first use).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "spec": "SceneSpec ViewSpec SpecError load_scene parse_scene dump_scene to_dict preset_names SCENES_DIR",
    "resolve": "ResolvedScene SceneMesh SUPPORT_GROUP resolve_scene view_eye_target view_camera",
    "placement": "Box Placement PlacementError place_on_floor place_on_chair place_on_bed penetration_depth support_gap",
    "robot_views": "SceneGeometry attach_robot scene_with_robot obstacles_for solve_view assist_trajectory robot_record",
    "sim_world": "SimWorld ground_truth_observation",
    "sensors": "simulate_scan simulate_touch sensor_measurements sensor_pose",
}))
