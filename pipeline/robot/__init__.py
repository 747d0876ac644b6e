"""The robot (HSR by default): description, kinematics, geometry, collision and IK. numpy/scipy
only -- never bpy or mathutils. See docs/robot.md.

Its public names, by module, are the table below (imported on first use).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "urdf": "URDF Link Joint Mimic Geometry RobotError load_urdf parse_urdf",
    "kinematics": "Robot RobotConfig RobotState BASE_DOFS",
    "geometry": "RobotMesh robot_meshes",
    "collision": "Obstacles Collision check check_batch",
    "ik": "IKResult camera_ik touch_ik touch_reachability",
}))
