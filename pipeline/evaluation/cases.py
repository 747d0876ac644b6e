"""The fixed, seeded case lists of the evaluation suites. A case is data: its scene spec (with the
image view, or the robot's start view, as ``spec.views[0]``), its group, subject, pose and start.

Every case is a pure function of (suite, index, seed, attempt): the same case whatever the worker
count or order. ``attempt`` > 0 redraws the random viewpoint of an occlusion case when the robot
cannot take the first one (the runner records which attempt was used).

Suites:
- ``occlusion`` (Table I analogue): ``OCCLUSION_KINDS`` cycle (standing, sitting, lying on a bed,
  under a blanket, the robot's arm in front of the camera), random pose around the group's
  library, random adult (163-187 cm, 60-110 kg), random viewpoint at 0.4-1.5 m.
- ``occlusion-far`` (the paper's Table I setting, like for like): the whole body in frame from
  2.5-4 m (no truncation), object occluders (a box between the camera and the person: a low wide one
  like a counter or a tall narrow one like a cabinet, ``FAR_KINDS``), otherwise as ``occlusion``.
- ``robot`` (Tables II and III analogue): ``NUM_SUBJECTS`` subjects × 8 standing + 8 sitting library
  poses; the start position cycles through the 8 at 45° (``all_starts``: every start per pose).
- ``blanket``: a person lying on a bed under a blanket (the paper's scenario), bedside starts.
- ``standing-aid``: a person rising from a chair; touches only along the lifting trajectory.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

from pipeline.loop.episode import START_HEIGHT_M, start_view
from pipeline.scene.spec import SceneSpec, ViewSpec, load_scene, parse_scene, to_dict

SUITES = ("occlusion", "occlusion-far", "robot", "blanket", "standing-aid")
IMAGE_SUITES = ("occlusion", "occlusion-far")  # one given image per case, Table I's rows
# the suites whose size a run may choose (``evaluate --cases N``): case i is the same in any size (the
# occlusion suites' cases and the blanket and standing-aid episodes are functions of their index
# alone; the robot suite is its 20 poses x 8 starts, ``--all-starts``)
SIZED_SUITES = IMAGE_SUITES + ("blanket", "standing-aid")

NUM_SUBJECTS = 10
STANDING_POSES = ("standing/neutral", "standing/arms_raised", "standing/reaching_forward", "standing/hand_on_hip",
                  "standing/leaning_forward", "standing/leaning_side", "standing/arms_crossed", "standing/waving")
SITTING_POSES = ("sitting/upright", "sitting/leaning_forward", "sitting/legs_crossed", "sitting/hands_on_knees",
                 "sitting/reaching_down", "sitting/leaning_back", "sitting/arms_crossed", "sitting/one_hand_raised")
LYING_POSES = ("lying/supine", "lying/one_knee_up", "lying/arms_on_chest", "lying/knees_up")

# occlusion cases cycle through these (10 per cycle): preset, occluder
OCCLUSION_KINDS = (
    ("standing", "none"), ("standing", "none"), ("standing", "arm"), ("sitting", "furniture"),
    ("sitting", "furniture"), ("sitting", "arm"), ("lying", "furniture"), ("blanket", "blanket"),
    ("blanket", "blanket"), ("standing", "none"),
)
OCCLUSION_DISTANCE_M = (0.4, 1.5)
OCCLUSION_LOOK_AT = ("Spine", "Pelvis", "Thorax", "Neck", "L Knee", "R Knee", "L Elbow", "R Elbow")
# the far suite's kinds (10 per cycle): preset, occluder ("box": an object between camera and person)
FAR_KINDS = (
    ("standing", "box"), ("standing", "none"), ("sitting", "box"), ("standing", "box"), ("sitting", "furniture"),
    ("lying", "box"), ("standing", "box"), ("sitting", "box"), ("lying", "furniture"), ("standing", "box"),
)
FAR_DISTANCE_M = (2.5, 4.0)
FAR_ROOM_M = (10.0, 10.0)
FAR_LOOK_AT = ("Pelvis", "Spine")
QUICK_SIZES = {"occlusion": 3, "occlusion-far": 3, "robot": 2, "blanket": 1, "standing-aid": 1}
FULL_SIZES = {"occlusion": 100, "occlusion-far": 100, "robot": 160, "blanket": 8, "standing-aid": 8}


@dataclasses.dataclass(frozen=True)
class Case:
    """One evaluation case.

    spec:     the scene (validated); ``spec.views[0]`` is the given image (occlusion) or the robot's
              start view (episodes)
    group:    "standing" | "sitting" | "lying"; occluder: "none" | "furniture" | "blanket" | "arm"
    subject:  subject index (robot suite) or None (a fresh random adult per case)
    start:    start position 0..7 (azimuth 45° × start) for episodes, else None
    """

    suite: str
    index: int
    case_id: str
    spec: SceneSpec
    group: str
    pose: str
    occluder: str = "none"
    subject: int | None = None
    start: int | None = None
    attempt: int = 0

    def to_dict(self) -> dict:
        return {"suite": self.suite, "index": self.index, "case_id": self.case_id, "group": self.group,
                "pose": self.pose, "occluder": self.occluder, "subject": self.subject, "start": self.start,
                "attempt": self.attempt, "seed": self.spec.seed, "view": to_dict(self.spec.views[0])}


QUICK_INDICES = {"robot": (0, 85)}  # one standing and one sitting episode


def suite_indices(suite: str, quick: bool, all_starts: bool = False) -> list[int]:
    """The case indices a run evaluates: all of the full suite, or the quick subset."""
    if quick and suite in QUICK_INDICES:
        return list(QUICK_INDICES[suite])
    return list(range(suite_size(suite, quick, all_starts)))


def suite_size(suite: str, quick: bool, all_starts: bool = False) -> int:
    if suite not in SUITES:
        raise ValueError(f"unknown suite {suite!r}; expected one of {', '.join(SUITES)}")
    n = (QUICK_SIZES if quick else FULL_SIZES)[suite]
    return n * 8 if (suite == "robot" and all_starts and not quick) else n


def _preset(name: str) -> dict:
    return to_dict(load_scene(name))


def _scene_seed(seed: int, index: int, attempt: int) -> int:
    return int(seed) * 1_000_000 + int(index) * 16 + int(attempt)


SUBJECTS_FILE = "subjects/paper10.yaml"  # under blend_assets/
_MASS_SLICE_ORDER = (0, 5, 2, 7, 4, 9, 1, 6, 3, 8)


def generate_subjects(n: int = NUM_SUBJECTS, seed: int = 0) -> list[dict]:
    """Draw ``n`` adults spread over the paper's range (slow: minutes, rejection sampling): subject k
    has a stature in the k-th of n equal slices of 163-187 cm and a mass in the
    ``_MASS_SLICE_ORDER[k]``-th of n equal slices of 60-110 kg (so stature and mass both spread and
    do not rise together). Each: phenotype mapping, height_m, mass_kg. The shipped table
    (``blend_assets/subjects/paper10.yaml``) is this function's output for n = 10, seed = 0:
    ``python -m pipeline.evaluation.cases --write-subjects``."""
    from pipeline.body import samplers
    from pipeline.body.model import PHENOTYPE_NAMES

    lo, hi = samplers.PAPER_HEIGHT_RANGE_M
    mlo, mhi = samplers.PAPER_MASS_RANGE_KG
    order = _MASS_SLICE_ORDER if n == len(_MASS_SLICE_ORDER) else tuple(range(n))
    out = []
    for k in range(n):
        band = (lo + (hi - lo) * k / n, lo + (hi - lo) * (k + 1) / n)
        j = order[k]
        mband = (mlo + (mhi - mlo) * j / n, mlo + (mhi - mlo) * (j + 1) / n)
        ph, h, m = samplers.sample_phenotype(np.random.default_rng([seed, 404, k]), 1, height_range_m=band,
                                             mass_range_kg=mband, return_measurements=True)
        out.append({"phenotype": {name: float(v) for name, v in zip(PHENOTYPE_NAMES, ph[0].tolist())},
                    "height_m": round(float(h[0]), 4), "mass_kg": round(float(m[0]), 2)})
    return out


@functools.lru_cache(maxsize=1)
def subjects() -> tuple[dict, ...]:
    """The robot suite's subjects (``blend_assets/subjects/paper10.yaml``, see ``generate_subjects``)."""
    from pipeline import parsing
    from pipeline.paths import ASSETS_DIR

    path = ASSETS_DIR / SUBJECTS_FILE
    data = parsing.load_yaml(path)
    return tuple(data["subjects"])


def _subject_and_view_direction(d: dict, rng: np.random.Generator, group: str) -> tuple[float, float]:
    """The draws the image suites share, in this order: a held-out pose and a random adult (set in
    the scene dict ``d``), the person's heading (lying: the bed's), then the view's azimuth (lying:
    from one of the bed's sides) and height. Returns (azimuth_deg, height_m)."""
    d["human"]["pose"] = "random-test"  # held-out poses only: no estimator or prior trains on them
    d["human"]["phenotype"] = "paper"
    d["human"]["yaw_deg"] = float(rng.uniform(-180.0, 180.0)) if group != "lying" else 0.0
    if group == "lying":  # from the bed's sides
        az = float(rng.uniform(50.0, 130.0)) + (180.0 if rng.random() < 0.5 else 0.0)
        return az, float(rng.uniform(1.15, 1.35))
    return float(rng.uniform(0.0, 360.0)), float(rng.uniform(1.0, 1.3))


def occlusion_case(index: int, seed: int = 0, attempt: int = 0) -> Case:
    """Case ``index`` of the occlusion suite (see the module docstring)."""
    preset, occluder = OCCLUSION_KINDS[index % len(OCCLUSION_KINDS)]
    rng = np.random.default_rng([seed, index, attempt, 101])
    d = _preset(preset)
    group = {"standing": "standing", "sitting": "sitting", "lying": "lying", "blanket": "lying"}[preset]
    d["name"] = f"occlusion-{index:04d}"
    d["seed"] = _scene_seed(seed, index, attempt)
    az, h = _subject_and_view_direction(d, rng, group)
    dist = float(rng.uniform(0.55, 1.5)) if group == "lying" else float(rng.uniform(*OCCLUSION_DISTANCE_M))
    look = OCCLUSION_LOOK_AT[int(rng.integers(len(OCCLUSION_LOOK_AT)))]
    if preset == "blanket":
        d["blanket"]["cover"] = ("lower_body", "full", "legs")[int(rng.integers(3))]
        d["blanket"]["size"] = [float(rng.uniform(1.5, 1.9)), float(rng.uniform(1.1, 1.6))]
    d["views"] = [{"name": "image", "azimuth_deg": round(az, 3), "height_m": round(h, 4), "distance_m": round(dist, 4),
                   "look_at": look}]
    d["robot"]["enabled"] = True
    spec = parse_scene(d, source=f"occlusion case {index}")
    return Case("occlusion", index, f"occ{index:04d}", spec, group, "random-test", occluder, None, None, attempt)


def _episode_spec(preset: str, name: str, seed: int, pose: str, phenotype: dict, view: ViewSpec, src: str) -> SceneSpec:
    d = _preset(preset)
    d["name"] = name
    d["seed"] = seed
    d["human"]["pose"] = pose
    d["human"]["phenotype"] = dict(phenotype)
    d["views"] = [to_dict(view)]
    d["robot"]["enabled"] = True
    return parse_scene(d, source=src)


def robot_case(index: int, seed: int = 0, all_starts: bool = False, attempt: int = 0) -> Case:
    """Episode ``index`` of the robot suite: standing episodes first (subject-major), then sitting.

    The start cycles through the 8 positions (``index % 8``), so each is used equally; with
    ``all_starts`` every (subject, pose) is run from all 8 (index = 8 × pose episode + start).
    ``attempt`` 1, 2 raise the start camera to 1.15, 1.3 m when 1.0 m is not reachable."""
    per_start = 8 if all_starts else 1
    ep, start = divmod(index, per_start) if all_starts else (index, index % 8)
    n_group = NUM_SUBJECTS * len(STANDING_POSES)
    group = "standing" if ep < n_group else "sitting"
    k = ep % n_group
    subject, p = divmod(k, len(STANDING_POSES))
    pose = (STANDING_POSES if group == "standing" else SITTING_POSES)[p]
    preset = "standing" if group == "standing" else "sitting"
    heights = (START_HEIGHT_M, 1.15, 1.3)
    view = start_view(start, heights[min(attempt, len(heights) - 1)])
    spec = _episode_spec(preset, f"robot-{index:04d}", _scene_seed(seed, index, 0), pose,
                         subjects()[subject]["phenotype"], view, f"robot case {index}")
    return Case("robot", index, f"rob{index:04d}", spec, group, pose, "furniture" if group == "sitting" else "none",
                subject, start, attempt)


def blanket_case(index: int, seed: int = 0, attempt: int = 0) -> Case:
    """Scenario: lying on a bed under a blanket; poses cycle over ``LYING_POSES``, subjects over
    the robot suite's, starts alternate between the two bedsides (azimuth 90°, 270°; 45° steps)."""
    pose = LYING_POSES[index % len(LYING_POSES)]
    subject = (3 * index + 1) % NUM_SUBJECTS
    start = 2 if index % 2 == 0 else 6
    heights = (1.25, 1.3, 1.15)
    view = start_view(start, heights[min(attempt, len(heights) - 1)], 0.75)
    spec = _episode_spec("blanket", f"blanket-{index:04d}", _scene_seed(seed, index, 0), pose,
                         subjects()[subject]["phenotype"], view, f"blanket case {index}")
    return Case("blanket", index, f"bla{index:04d}", spec, "lying", pose, "blanket", subject, start, attempt)


def standing_aid_case(index: int, seed: int = 0, attempt: int = 0) -> Case:
    """Scenario: rising from a chair, the hand on the lifting trajectory (the preset's assist
    section); the robot starts at the person's right side (azimuth -90°, low), as in the paper's
    figure, or at other starts for later indices (-90°, -45°, 0°, ...)."""
    subject = (7 * index + 2) % NUM_SUBJECTS
    start = (6 + index) % 8
    heights = (1.0, 1.15, 1.3)
    view = start_view(start, heights[min(attempt, len(heights) - 1)])
    spec = _episode_spec("standing-aid", f"standing-aid-{index:04d}", _scene_seed(seed, index, 0), "sitting/rising",
                         subjects()[subject]["phenotype"], view, f"standing-aid case {index}")
    return Case("standing-aid", index, f"aid{index:04d}", spec, "sitting", "sitting/rising", "furniture", subject, start,
                attempt)


def far_case(index: int, seed: int = 0, attempt: int = 0) -> Case:
    """Case ``index`` of the far suite (see the module docstring): held-out poses, a random adult,
    the robot's head camera 2.5-4 m away looking at the pelvis or spine, and (kind "box") a box on
    the floor 35-65 % of the way to the camera (45-65 % by a bed), a few degrees off the line of
    sight: low and wide (0.6-1.2 x 0.3-0.6 x 0.6-1.0 m) or tall and narrow (0.25-0.45 x 0.25-0.45
    x 1.5-2.0 m), shifted sideways by up to 0.25 / 0.35 m."""
    preset, occluder = FAR_KINDS[index % len(FAR_KINDS)]
    rng = np.random.default_rng([seed, index, attempt, 202])
    d = _preset(preset)
    group = preset
    d["name"] = f"far-{index:04d}"
    d["seed"] = _scene_seed(seed, index, attempt)
    d["room"]["size"] = list(FAR_ROOM_M)
    az, h = _subject_and_view_direction(d, rng, group)
    dist = float(rng.uniform(*FAR_DISTANCE_M))
    look = FAR_LOOK_AT[int(rng.integers(len(FAR_LOOK_AT)))]
    d["views"] = [{"name": "image", "azimuth_deg": round(az, 3), "height_m": round(h, 4), "distance_m": round(dist, 4),
                   "look_at": look}]
    if occluder == "box":
        tall = bool(rng.random() < 0.5)
        if tall:
            size = [rng.uniform(0.25, 0.45), rng.uniform(0.25, 0.45), rng.uniform(1.5, 2.0)]
            lateral = rng.uniform(-0.35, 0.35)
        else:
            size = [rng.uniform(0.6, 1.2), rng.uniform(0.3, 0.6), rng.uniform(0.6, 1.0)]
            lateral = rng.uniform(-0.25, 0.25)
        frac = rng.uniform(0.45, 0.65) if group == "lying" else rng.uniform(0.35, 0.65)
        d["occluders"] = [{"name": "tall" if tall else "low", "azimuth_deg": round(az + float(rng.uniform(-8.0, 8.0)), 3),
                           "distance_m": round(float(frac * dist), 4), "lateral_m": round(float(lateral), 4),
                           "size": [round(float(x), 4) for x in size]}]
    d["robot"]["enabled"] = True
    spec = parse_scene(d, source=f"occlusion-far case {index}")
    return Case("occlusion-far", index, f"far{index:04d}", spec, group, "random-test", occluder, None, None, attempt)


CASE_FUNCTIONS = {"occlusion": occlusion_case, "occlusion-far": far_case, "robot": robot_case,
                  "blanket": blanket_case, "standing-aid": standing_aid_case}
MAX_ATTEMPTS = {"occlusion": 12, "occlusion-far": 12, "robot": 3, "blanket": 3, "standing-aid": 3}


def make_case(suite: str, index: int, seed: int = 0, attempt: int = 0, all_starts: bool = False) -> Case:
    if suite == "robot":
        return robot_case(index, seed, all_starts, attempt)
    return CASE_FUNCTIONS[suite](index, seed, attempt)


if __name__ == "__main__":
    import sys

    if sys.argv[1:] == ["--write-subjects"]:
        import yaml

        from pipeline.paths import ASSETS_DIR

        path = ASSETS_DIR / SUBJECTS_FILE
        path.parent.mkdir(parents=True, exist_ok=True)
        text = ("# The robot suite's 10 subjects: pipeline.evaluation.cases.generate_subjects(10, seed=0)\n"
                "# (statures 163-187 cm and masses 60-110 kg, each spread over 10 slices; Anny phenotypes)\n"
                + yaml.safe_dump({"subjects": generate_subjects()}, sort_keys=False))
        path.write_text(text)
        print(f"wrote {path}")
    else:
        print("usage: python -m pipeline.evaluation.cases --write-subjects", file=sys.stderr)
        sys.exit(2)
