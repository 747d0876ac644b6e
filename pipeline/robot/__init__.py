"""The robot (HSR by default): description, kinematics, geometry, collision and IK. numpy/scipy
only -- never bpy or mathutils. See docs/robot.md."""
from pipeline.robot.urdf import Geometry, Joint, Link, Mimic, RobotError, URDF, load_urdf, parse_urdf
from pipeline.robot.kinematics import BASE_DOFS, Robot, RobotConfig, RobotState
from pipeline.robot.geometry import RobotMesh, robot_meshes
from pipeline.robot.collision import Collision, Obstacles, check, check_batch
from pipeline.robot.ik import IKResult, camera_ik, touch_ik, touch_reachability

__all__ = [
    "BASE_DOFS", "Collision", "Geometry", "IKResult", "Joint", "Link", "Mimic", "Obstacles", "Robot",
    "RobotConfig", "RobotError", "RobotMesh", "RobotState", "URDF", "camera_ik", "check", "check_batch",
    "load_urdf", "parse_urdf", "robot_meshes", "touch_ik", "touch_reachability",
]
