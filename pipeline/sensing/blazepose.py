"""BlazePose (MediaPipe Pose) as a :class:`pipeline.sensing.detections.Detector`: a real, pretrained 2D detector.

Optional: needs the ``blazepose`` extra (``pip install -e .[blazepose]``, which installs
``mediapipe==0.10.21``); mediapipe is imported only when a detector is first used. Runs offline on
the CPU with the two TFLite models that ship inside the mediapipe wheel (the pose detector and the
"full" pose landmark model, ``model_complexity=1``), through mediapipe's legacy
``mp.solutions.pose`` API in static-image mode. See docs/detectors.md.

BlazePose's 33 landmarks are mapped to the 17 COCO keypoints (:data:`COCO_FROM_BLAZEPOSE`);
coordinates are converted to this project's pixel convention (pixel centres at integer
coordinates, docs/conventions.md); a keypoint's confidence is BlazePose's landmark visibility, and 0
for a landmark that falls outside the image. No bpy here.
"""
from __future__ import annotations

import atexit
import os
import sys
import weakref

import numpy as np

from pipeline.body import skeleton
from pipeline.sensing.detections import NUM_KEYPOINTS, Detection2D

INSTALL_HINT = "pip install -e .[blazepose]"

# BlazePose's 33 landmark names, in its output order.
BLAZEPOSE_LANDMARK_NAMES: list[str] = [
    "nose",
    "left_eye_inner", "left_eye", "left_eye_outer",
    "right_eye_inner", "right_eye", "right_eye_outer",
    "left_ear", "right_ear", "mouth_left", "mouth_right",
    "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist", "left_pinky", "right_pinky",
    "left_index", "right_index", "left_thumb", "right_thumb",
    "left_hip", "right_hip", "left_knee", "right_knee",
    "left_ankle", "right_ankle", "left_heel", "right_heel",
    "left_foot_index", "right_foot_index",
]
NUM_BLAZEPOSE_LANDMARKS = len(BLAZEPOSE_LANDMARK_NAMES)

# COCO keypoint (skeleton.COCO_KEYPOINT_NAMES order) -> BlazePose landmark index. Every COCO name has
# a BlazePose landmark of the same name ("left_eye"/"right_eye" are BlazePose's eye centres; its
# inner/outer eye corners are not used). "left" is the person's left in both.
COCO_FROM_BLAZEPOSE: np.ndarray = np.array(
    [BLAZEPOSE_LANDMARK_NAMES.index(name) for name in skeleton.COCO_KEYPOINT_NAMES], dtype=np.int64
)
assert len(COCO_FROM_BLAZEPOSE) == NUM_KEYPOINTS

_LANDMARK_MODEL_FILES = {0: "pose_landmark_lite.tflite", 1: "pose_landmark_full.tflite", 2: "pose_landmark_heavy.tflite"}


_LIVE: "weakref.WeakSet" = weakref.WeakSet()  # the mediapipe graphs' owners still open


def _close_live_graphs() -> None:
    """Close every mediapipe graph still open while the interpreter is whole (atexit): a graph
    closed from ``__del__`` during interpreter finalisation never returns (the process hangs at
    exit: seen with a detector held by a module global)."""
    for owner in list(_LIVE):
        try:
            owner.close()
        except Exception:  # pragma: no cover - best effort at exit
            pass


atexit.register(_close_live_graphs)


def track_graph_owner(owner) -> None:
    """Register an object with a ``close()`` that owns mediapipe graphs (closed at exit)."""
    _LIVE.add(owner)


def _import_mediapipe():
    try:
        import mediapipe as mp  # noqa: PLC0415 (optional dependency, imported lazily)
    except ImportError as e:
        raise ImportError(
            f"BlazePoseDetector needs mediapipe, which is an optional extra: {INSTALL_HINT} "
            f"(or pip install mediapipe==0.10.21); import failed: {e}"
        ) from e
    return mp


def mediapipe_available() -> bool:
    """True when mediapipe can be imported (the ``blazepose`` extra is installed)."""
    try:
        _import_mediapipe()
    except ImportError:
        return False
    return True


class BlazePoseDetector:
    """COCO-17 keypoints from MediaPipe BlazePose, run on ``observation.rgb``.

    min_detection_confidence: the pose detector's score threshold (mediapipe's
                              ``min_detection_confidence``); below it: no person found
    model_complexity:         BlazePose landmark model: 1 = "full" (ships in the mediapipe wheel).
                              0 ("lite") and 2 ("heavy") are downloaded by mediapipe from the network
                              the first time; this class refuses them unless the model file is
                              already inside the installed mediapipe package (it never downloads)
    min_presence_confidence:  the landmark model's pose-presence threshold (mediapipe's
                              ``min_tracking_confidence``, which in static-image mode gates the
                              landmarks of the single image); below it: no person found

    One mediapipe graph is built on first use and reused (call :meth:`close`, or use the detector
    as a context manager, to free it). Not thread-safe: use one detector per thread.
    """

    name = "blazepose"

    def __init__(
        self,
        min_detection_confidence: float = 0.5,
        model_complexity: int = 1,
        min_presence_confidence: float = 0.5,
    ):
        for label, value in (
            ("min_detection_confidence", min_detection_confidence),
            ("min_presence_confidence", min_presence_confidence),
        ):
            if not (0.0 <= float(value) <= 1.0):
                raise ValueError(f"BlazePoseDetector: {label} must lie in [0, 1], got {value!r}")
        if model_complexity not in _LANDMARK_MODEL_FILES:
            raise ValueError(f"BlazePoseDetector: model_complexity must be 0, 1 or 2, got {model_complexity!r}")
        self.min_detection_confidence = float(min_detection_confidence)
        self.model_complexity = int(model_complexity)
        self.min_presence_confidence = float(min_presence_confidence)
        self._pose = None
        self._segmenter = None
        self._mp = _import_mediapipe()  # fail early, with the install hint, if the extra is missing
        self._check_model_file()
        track_graph_owner(self)

    def _check_model_file(self) -> None:
        model_dir = os.path.join(os.path.dirname(self._mp.__file__), "modules", "pose_landmark")
        path = os.path.join(model_dir, _LANDMARK_MODEL_FILES[self.model_complexity])
        if not os.path.isfile(path):
            raise ValueError(
                f"BlazePoseDetector: model_complexity={self.model_complexity} needs {path}, which the "
                "mediapipe wheel does not ship (mediapipe would download it); use model_complexity=1"
            )

    def _graph(self):
        if self._pose is None:
            self._pose = self._mp.solutions.pose.Pose(
                static_image_mode=True,
                model_complexity=self.model_complexity,
                smooth_landmarks=False,
                enable_segmentation=False,
                min_detection_confidence=self.min_detection_confidence,
                min_tracking_confidence=self.min_presence_confidence,
            )
        return self._pose

    @property
    def segmenter(self):
        """The person segmenter that goes with BlazePose: mediapipe's selfie segmentation on the same
        RGB image (:class:`pipeline.sensing.segmentation.SelfieSegmenter`): no ground-truth mask."""
        if self._segmenter is None:
            from pipeline.sensing.segmentation import SelfieSegmenter

            self._segmenter = SelfieSegmenter()
        return self._segmenter

    def close(self) -> None:
        if self._pose is not None:
            self._pose.close()
            self._pose = None
        if self._segmenter is not None:
            self._segmenter.close()
            self._segmenter = None

    def __enter__(self) -> "BlazePoseDetector":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):
        if sys.is_finalizing():  # closed by the atexit hook already; a close now would hang
            return
        try:
            self.close()
        except Exception:  # pragma: no cover - a half-built object
            pass

    def landmarks(self, rgb: np.ndarray) -> np.ndarray | None:
        """BlazePose's raw output for an (H, W, 3) uint8 RGB image: (33, 4) array of
        (u, v, z, visibility) with u, v in pixels (pixel centres at integer coordinates) and z
        mediapipe's relative depth (same scale as x, in image widths); None when no person is found."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"BlazePoseDetector: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        h, w = rgb.shape[:2]
        result = self._graph().process(np.ascontiguousarray(rgb))
        if result.pose_landmarks is None:
            return None
        out = np.array(
            [(lm.x, lm.y, lm.z, lm.visibility) for lm in result.pose_landmarks.landmark], dtype=np.float64
        )
        if out.shape != (NUM_BLAZEPOSE_LANDMARKS, 4):
            raise RuntimeError(f"BlazePoseDetector: expected 33 landmarks, got {out.shape[0]}")
        # mediapipe's normalised coordinates span the image edges: x = 0 is the left edge of pixel
        # column 0, x = 1 the right edge of the last one; our pixel centres lie at integer u.
        out[:, 0] = out[:, 0] * w - 0.5
        out[:, 1] = out[:, 1] * h - 0.5
        return out

    def detect(self, observation) -> Detection2D:
        rgb = observation.rgb
        h, w = np.asarray(rgb).shape[:2]
        image_size = (int(w), int(h))
        lm = self.landmarks(rgb)
        if lm is None:
            return Detection2D.empty(self.name, image_size, message="blazepose: no person found")
        coco = lm[COCO_FROM_BLAZEPOSE]
        uv = coco[:, :2]
        confidence = np.clip(np.nan_to_num(coco[:, 3], nan=0.0), 0.0, 1.0)
        in_image = (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= -0.5) & (uv[:, 0] <= w - 0.5)
            & (uv[:, 1] >= -0.5) & (uv[:, 1] <= h - 0.5)
        )
        confidence = np.where(in_image, confidence, 0.0)
        n = int(np.count_nonzero(confidence > 0))
        return Detection2D(
            self.name, np.where(in_image[:, None], uv, 0.0), confidence, True,
            f"blazepose: ok ({n}/{NUM_KEYPOINTS} keypoints in the image)", image_size,
        )
