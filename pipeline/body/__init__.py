"""The body: the torch device, Anny, its skeleton and parts, joint limits, the pose library, samplers, appearance, the down-sampled surface.

Its public names, by module, are the table below (imported on first use).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "model": "BodyModel BodyParams BodyOutput PHENOTYPE_NAMES stack_params",
    "device": "torch_device to_device to_cpu device_discipline DeviceError",
    "skeleton": "EVAL_JOINT_NAMES COCO_KEYPOINT_NAMES POSE_JOINTS joints_by_name part_of_bone",
    "joint_limits": "JointLimits load_joint_limits default_joint_limits",
    "pose_library": "PoseEntry PoseNotFoundError load_pose_library pose_names get_pose GROUPS",
    "samplers": "sample_pose sample_phenotype measure_body",
    "appearance": "face_regions clothing_fields",
    "surface": "DownsampledSurface downsampled_surface point_to_surface nearest_vertex vertex_normals",
}))
