"""BlazePose behind the Detector interface (pipeline/sensing/blazepose.py).

The tests that run the model need the optional ``blazepose`` extra (mediapipe), which the test
set-up installs (scripts/setup.sh); they are skipped without it, except in CI, where they fail. Their images are Workbench renders of tests/data/blazepose/scene.yaml (the standing
preset in a 10 m room), made with

    hmr-studio render --scene tests/data/blazepose/scene.yaml --out /tmp/bp

and copied (rgb.png re-encoded losslessly at PNG level 9, labels.json as written) to
tests/data/blazepose/<view>/: "far" is the whole person at 3 m, "front" the default truncated view
at 0.7 m.
"""
from __future__ import annotations

import json
import pathlib
import sys

import cv2
import numpy as np
import pytest

from pipeline.body import skeleton
from pipeline.sensing.blazepose import BLAZEPOSE_LANDMARK_NAMES, COCO_FROM_BLAZEPOSE, BlazePoseDetector
from pipeline.camera import Camera, Intrinsics
from pipeline.sensing.detections import NUM_KEYPOINTS, Detection2D
from pipeline.sensing.world import Observation

DATA = pathlib.Path(__file__).resolve().parents[2] / "data" / "blazepose"
MAX_ERROR_PX = 25.0


def load_view(name: str) -> tuple[Observation, dict]:
    view = DATA / name
    bgr = cv2.imread(str(view / "rgb.png"), cv2.IMREAD_COLOR)
    assert bgr is not None, view
    labels = json.loads((view / "labels.json").read_text())
    K = np.asarray(labels["K"])
    w, h = labels["image_size"]
    camera = Camera(Intrinsics(K[0, 0], K[1, 1], K[0, 2], K[1, 2], w, h), np.asarray(labels["world_from_camera"]))
    return Observation(rgb=cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), camera=camera), labels


def ground_truth(labels: dict) -> tuple[np.ndarray, np.ndarray]:
    """(17, 2) uv and (17,) visible, COCO order."""
    kp = labels["keypoints"]
    uv = np.array([kp[n]["uv"] for n in skeleton.COCO_KEYPOINT_NAMES], dtype=np.float64)
    visible = np.array([kp[n]["visible"] for n in skeleton.COCO_KEYPOINT_NAMES], dtype=bool)
    return uv, visible


# ---- no mediapipe needed ---------------------------------------------------------------------


def test_mapping_takes_the_same_named_blazepose_landmark_for_every_coco_keypoint():
    assert len(BLAZEPOSE_LANDMARK_NAMES) == 33
    assert COCO_FROM_BLAZEPOSE.shape == (NUM_KEYPOINTS,)
    assert [BLAZEPOSE_LANDMARK_NAMES[i] for i in COCO_FROM_BLAZEPOSE] == skeleton.COCO_KEYPOINT_NAMES
    # eye centres, not the inner/outer corners
    assert COCO_FROM_BLAZEPOSE[1] == 2 and COCO_FROM_BLAZEPOSE[2] == 5


def test_without_mediapipe_the_detector_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "mediapipe", None)  # makes `import mediapipe` fail
    with pytest.raises(ImportError, match=r"pip install -e \.\[blazepose\]"):
        BlazePoseDetector()


# ---- with mediapipe --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def detector(mediapipe):
    with BlazePoseDetector() as d:
        yield d


def test_finds_the_whole_person_at_3m(detector):
    obs, labels = load_view("far")
    det = detector.detect(obs)
    assert isinstance(det, Detection2D)
    assert det.detector == "blazepose" and det.person_found, det.message
    assert det.image_size == (640, 480)
    gt_uv, visible = ground_truth(labels)
    assert visible.all()  # the whole body is in the frame and unoccluded
    assert np.all(det.confidence[visible] > 0.5)
    err = np.linalg.norm(det.keypoints_uv - gt_uv, axis=1)
    assert np.all(err[visible] < MAX_ERROR_PX), dict(zip(skeleton.COCO_KEYPOINT_NAMES, err.round(1)))
    # as observed: every keypoint within 6 px, median about 2 px
    assert np.median(err[visible]) < 4.0


def test_is_deterministic_and_reuses_its_graph(detector):
    obs, _ = load_view("far")
    a, b = detector.detect(obs), detector.detect(obs)
    np.testing.assert_array_equal(a.keypoints_uv, b.keypoints_uv)
    np.testing.assert_array_equal(a.confidence, b.confidence)


def test_finds_no_person_in_the_truncated_view_at_0_7m(detector):
    obs, _ = load_view("front")
    det = detector.detect(obs)
    assert not det.person_found
    assert det.message == "blazepose: no person found"
    assert det.detector == "blazepose" and det.image_size == (640, 480)
    assert np.all(det.confidence == 0)


def test_a_low_detection_threshold_at_0_7m_hallucinates_a_head_on_the_chest(mediapipe):
    """Observed behaviour, kept as a test so a change of model or threshold shows: with
    min_detection_confidence=0.1 BlazePose accepts the truncated torso and puts a face (nose, eyes,
    ears at visibility ~1) on the chest, about 300 px below the true (out-of-frame) head."""
    obs, labels = load_view("front")
    with BlazePoseDetector(min_detection_confidence=0.1) as d:
        det = d.detect(obs)
    assert det.person_found
    gt_uv, visible = ground_truth(labels)
    head = slice(0, 5)  # nose, eyes, ears
    assert not visible[head].any() and np.all(gt_uv[head, 1] < 0)  # the true head is above the frame
    assert np.all(det.confidence[head] > 0.9)  # ... yet reported inside it, confidently
    assert np.all(det.keypoints_uv[head, 1] >= 0)
    assert np.all(np.linalg.norm(det.keypoints_uv[head] - gt_uv[head], axis=1) > 150)


def test_rejects_images_that_are_not_uint8_rgb(detector):
    with pytest.raises(ValueError, match="uint8"):
        detector.landmarks(np.zeros((48, 64, 3), dtype=np.float32))
    with pytest.raises(ValueError, match="uint8"):
        detector.landmarks(np.zeros((48, 64), dtype=np.uint8))


def test_a_blank_image_has_no_person(detector):
    obs, _ = load_view("far")
    blank = Observation(rgb=np.full((480, 640, 3), 128, dtype=np.uint8), camera=obs.camera)
    det = detector.detect(blank)
    assert not det.person_found and det.message == "blazepose: no person found"


def test_rejects_bad_settings():
    with pytest.raises(ValueError, match="min_detection_confidence"):
        BlazePoseDetector(min_detection_confidence=1.5)
    with pytest.raises(ValueError, match="model_complexity"):
        BlazePoseDetector(model_complexity=3)


def test_refuses_a_landmark_model_the_wheel_does_not_ship(mediapipe):
    """model_complexity 0 and 2 would make mediapipe download a model at run time."""
    mp = mediapipe
    lite = pathlib.Path(mp.__file__).parent / "modules" / "pose_landmark" / "pose_landmark_lite.tflite"
    if lite.exists():
        pytest.skip("this mediapipe install already has the lite model")
    with pytest.raises(ValueError, match="use model_complexity=1"):
        BlazePoseDetector(model_complexity=0)


def test_a_process_holding_open_graphs_exits_promptly(mediapipe, tmp_path):
    """A detector and a segmenter left open in a module global: mediapipe's close from ``__del__``
    during interpreter finalisation never returned (the process hung at exit); the atexit hook
    closes them first."""
    import subprocess

    script = tmp_path / "hold.py"
    script.write_text(
        "import numpy as np\n"
        "from pipeline.sensing.blazepose import BlazePoseDetector\n"
        "from pipeline.sensing.segmentation import SelfieSegmenter\n"
        "img = np.zeros((480, 640, 3), np.uint8)\n"
        "DET = BlazePoseDetector()\n"
        "SEG = SelfieSegmenter()\n"
        "assert DET.landmarks(img) is None\n"
        "SEG.scores(img)\n"
        "print('done', flush=True)\n"
    )
    root = pathlib.Path(__file__).resolve().parents[3]
    proc = subprocess.run([sys.executable, str(script)], cwd=root, capture_output=True, text=True, timeout=60,
                          env={**__import__("os").environ, "PYTHONPATH": str(root)})
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "done" in proc.stdout
