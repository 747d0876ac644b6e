"""What a robot senses: the world boundary, measurements, detections, detectors, segmenters, the leg detector.

Its public names, by module, are the table below (imported on first use).
"""
from pipeline import exports_of, lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, exports_of({
    "world": "World Observation protocol_members",
    "measurements": "LidarScan TouchContact SurfacePoints surface_points FreeSpaceCapsule",
    "detections": "Detection2D Detector Evidence NUM_KEYPOINTS Support as_support",
    "simulated_detector": "SimulatedDetector simulated_silhouette simulated_occluders observation_evidence",
    "segmentation": "SimulatedSegmenter SelfieSegmenter known_occluders",
    "blazepose": "BlazePoseDetector mediapipe_available",
    "leg_detector": "LegDetectorParams LegCluster LegDetection detect_legs map_ranges",
}))
