"""Estimation: the camera estimator, pose priors, pose distributions, uncertainty, sensor fusion.

Its public names, by module, are the table below (imported on first use).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "estimator": "CameraEstimator EstimatorConfig",
    "prior": "PosePrior PhenotypePrior GaussianPrior default_pose_prior",
    "distribution": "PoseDistribution PoseDistributionBase GaussianPoseDistribution moment_matched params_to_vector vector_to_params sample_gaussian",
    "flow_distribution": "FlowPoseDistribution flow_distribution",
    "uncertainty": "Uncertainty uncertainty vertex_sigma joint_sigma",
    "fusion": "FusionConfig FusionResult fuse posterior_after closest_sample free_space_cost",
    "flow": "ConditionalFlow FlowConfig TargetCodec Targets camera_attitude",
    "training_data": "TrainingDataGenerator TrainingDataConfig TrainingBatch PoseSource PhenotypeSource DetectorModel",
    "training": "Trainer TrainingConfig load_weights",
    "learned": "LearnedEstimator",
    "gated": "DepthGatedEstimator",
    "conformance": "check_estimator",
    "detector_models": "BlazePoseLikeDetectorModel",
}))
