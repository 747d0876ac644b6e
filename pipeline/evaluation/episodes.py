"""Closed-loop episodes (Tables II/III and the two scenarios) turned into table rows.

The five rows of the paper's robot tables share one episode (two images: the start view and the
chosen view), so an episode costs two captures, not ten:

========================  ====================  ==========================================
row                       loop stage            what it has fused
========================  ====================  ==========================================
``camera_start``          ``initial``           the start view only
``active_camera``         ``camera``            + the chosen view (both images refitted)
``touch``                 ``touch``             + k touches
``lidar``                 ``lidar_only``        + the LiDAR's leg points (no touches)
``touch_lidar``           ``final``             + touches and LiDAR
========================  ====================  ==========================================
"""
from __future__ import annotations

import numpy as np
import torch

from pipeline.body.model import BodyParams
from pipeline.visibility.ground_truth import INSTANCE_IDS
from pipeline.evaluation.calibration import calibration_record
from pipeline.evaluation.metrics import error_table

ROWS: tuple[tuple[str, str], ...] = (
    ("camera_start", "initial"), ("active_camera", "camera"), ("touch", "touch"),
    ("lidar", "lidar_only"), ("touch_lidar", "final"),
)
ROW_LABELS = {
    "camera_start": "camera (start view)", "active_camera": "+ active camera", "touch": "+ active camera + touch",
    "lidar": "+ active camera + LiDAR", "touch_lidar": "+ active camera + touch + LiDAR",
}
# the paper's check marks (camera, touch, LiDAR) per row
ROW_SENSORS = {"camera_start": ("", "", ""), "active_camera": ("x", "", ""), "touch": ("x", "x", ""),
               "lidar": ("x", "", "x"), "touch_lidar": ("x", "x", "x")}


def params_record(p: BodyParams) -> dict:
    """Batch-1 parameters as plain lists (pose (19, 3) rad, global_orient, transl, phenotype)."""
    return {k: t[0].double().tolist() for k, t in zip(("pose", "global_orient", "transl", "phenotype"), p.tensors())}


def params_from_record(d: dict) -> BodyParams:
    return BodyParams(*(torch.tensor([d[k]], dtype=torch.float32) for k in ("pose", "global_orient", "transl", "phenotype")))


def leg_report(scan, legs) -> dict:
    """What the leg detector kept, judged by the scan's ground truth (``hit_instance``): clusters,
    accepted ones, accepted ones that are not the person (blanket, furniture, walls, robot), and
    how many clusters lay mostly on the blanket (all must be rejected)."""
    if scan is None or legs is None:
        return {"clusters": 0, "accepted": 0, "accepted_not_human": 0, "blanket_clusters": 0, "blanket_accepted": 0}
    human, blanket = INSTANCE_IDS["human"], INSTANCE_IDS["blanket"]
    hi = scan.hit_instance
    acc_nh = bl = bl_acc = 0
    for c in legs.clusters:
        if hi is None or len(c.indices) == 0:
            continue
        ids, counts = np.unique(hi[c.indices], return_counts=True)
        major = int(ids[np.argmax(counts)])
        if c.accepted and major != human:
            acc_nh += 1
        if major == blanket:
            bl += 1
            bl_acc += int(c.accepted)
    return {"clusters": len(legs.clusters), "accepted": int(sum(c.accepted for c in legs.clusters)),
            "accepted_not_human": acc_nh, "blanket_clusters": bl, "blanket_accepted": bl_acc,
            "leg_points": int(legs.leg_mask.sum())}


def stage_metrics(episode, gt_joints: np.ndarray) -> dict:
    """``metrics.json``'s stages: per stage of ``episode``, the absolute errors (mm) per table joint,
    MPJPE and PA-MPJPE (ours and the paper's 14 joints) against ``gt_joints`` (17, 3), the stage's
    seconds, and the calibration of its samples' joints (``stage_calibration``; None without samples)."""
    return {"stages": [{"name": s.name, **error_table(s.joints, gt_joints), "seconds": s.seconds,
                        "calibration": stage_calibration(s, gt_joints)}
                       for s in episode.stages]}


def touch_counts(contacts: list) -> dict:
    """What the touches of one episode did (``Episode.contacts``): attempts (targets sent to the
    world), ik_failures (the touch IK refused the target), misses (the palm met nothing within its
    travel), on_map (felt the floor or furniture: not fused), on_person (felt the person, by the
    ground truth's ``hit_instance`` where the world gives it, else any fused contact), other (felt
    something else, e.g. the blanket or the robot, and was fused); backed_off: attempts whose
    pre-touch pose the world's IK refused and that were tried once more from the longest standoff
    (counted once, by the outcome of the second try)."""
    out = {"attempts": len(contacts), "ik_failures": 0, "misses": 0, "on_map": 0, "on_person": 0, "other": 0,
           "backed_off": int(sum(bool(c.get("backed_off")) for c in contacts))}
    for c in contacts:
        t = c["contact"]
        if not t.success:
            out["ik_failures" if str(t.reason).startswith("IK:") else "misses"] += 1
        elif c.get("on_map", False):
            out["on_map"] += 1
        elif getattr(t, "hit_instance", None) is None or int(t.hit_instance) == INSTANCE_IDS["human"]:
            out["on_person"] += 1
        else:
            out["other"] += 1
    return out


def stage_calibration(stage, gt_joints: np.ndarray, gt_vertices: np.ndarray | None = None, faces=None) -> dict | None:
    """``calibration.calibration_record`` of a loop stage's samples against the truth (joints
    (17, 3), optional vertices (V, 3) and the model's faces for the normals); None when the stage
    kept no samples."""
    sj = getattr(stage, "sample_joints", None)
    if sj is None:
        return None
    with_v = gt_vertices is not None and faces is not None and getattr(stage, "sample_vertices", None) is not None
    return calibration_record(sj, stage.joints, gt_joints, stage.sample_vertices if with_v else None,
                              stage.vertices if with_v else None, gt_vertices if with_v else None,
                              faces if with_v else None)


def episode_record(episode, gt_joints: np.ndarray, gt_vertices: np.ndarray | None = None, faces=None) -> dict:
    """rows (per ``ROWS``: ``metrics.error_table``), what the loop did, its timings, the final ML,
    and ``calibration`` per row whose stage kept its samples (along the normals too when the true
    mesh ``gt_vertices`` (V, 3) and ``faces`` are given)."""
    stages = {s.name: s for s in episode.stages}
    rows = {row: error_table(stages[stage].joints, gt_joints) for row, stage in ROWS if stage in stages}
    calib = {row: c for row, stage in ROWS if stage in stages
             and (c := stage_calibration(stages[stage], gt_joints, gt_vertices, faces)) is not None}
    cam = stages["camera"].info
    contacts = [{"vertex": c["vertex"], "success": bool(c["contact"].success) and not c.get("on_map", False),
                 "on_map": bool(c.get("on_map", False)), "reason": c["contact"].reason,
                 "what": getattr(c["contact"], "hit_instance", None)} for c in episode.contacts]
    for c in contacts:
        if c["what"] is not None:
            c["what"] = int(c["what"])
    det = {k: {"detector": d.detector, "person_found": bool(d.person_found),
               "keypoints": int((np.asarray(d.confidence) > 0).sum())} for k, d in episode.detections.items()}
    # the map's check of each detection (pipeline.loop.closed_loop: ClosedLoop._contradicted)
    checks = {k: v for st in ("initial", "camera") if st in stages
              for k, v in stages[st].info.get("detection_check", {}).items()}
    return {
        "rows": rows,
        "loop": {"chosen_view": cam.get("chosen"), "views_reachable": cam.get("reachable"),
                 "contacts": contacts, "num_contacts": int(sum(c["success"] for c in contacts)),
                 "touch_counts": touch_counts(episode.contacts),
                 "legs": leg_report(episode.scan, episode.legs), "detections": det,
                 **({"detection_check": checks} if checks else {}),
                 # the start view's second start (LoopConfig.placed_start): both objectives, which kept
                 **({"placed_start": stages["initial"].info["placed_start"]}
                    if "initial" in stages and "placed_start" in stages["initial"].info else {})},
        "timings": {k: [float(x) for x in v] for k, v in episode.timings.items()},
        "final_ml": params_record(stages["final"].ml),
        "calibration": calib,
    }
