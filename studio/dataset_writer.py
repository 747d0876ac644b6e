"""Writing scenes and views to disk, atomically (every file via a temporary name and a rename; each
view folder is assembled under a unique hidden name, ``views/.<name>.partial-XXXXXXXX`` from
``tempfile``, and renamed when complete, so a killed run leaves only whole views behind and can be
resumed; the next run of the same folder removes the partial ones). The folder itself is claimed by
the CLI (``pipeline.files.claim_output_dir``) before anything is written here.

Layout::

    DIR/scene.yaml   resolved scene spec (with its seed)
    DIR/gt.json      body parameters, phenotype, translation, joints3d, keypoints3d, placement
    DIR/human.ply    ground-truth mesh, world frame (binary PLY, per-vertex body-part id)
    DIR/views/<name>/{rgb.png, depth.npy, instance.png, parts.png, vertex_visibility.npy, labels.json}
"""
from __future__ import annotations

import io
import json
import pathlib

import cv2
import numpy as np

from pipeline.body import skeleton
from pipeline.files import atomic_write_dir
from pipeline.visibility.ground_truth import INSTANCE_IDS, PointFlags
from pipeline.sensing.world import Observation

VIEW_FILES = ("rgb.png", "depth.npy", "instance.png", "parts.png", "vertex_visibility.npy", "labels.json")


def png_bytes(image: np.ndarray) -> bytes:
    """PNG of a (H, W) uint8 id image or a (H, W, 3) uint8 RGB image."""
    img = image[:, :, ::-1] if image.ndim == 3 else image
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(img))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """A compressed .npz of named arrays (no pickles)."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **{k: np.asarray(v) for k, v in arrays.items()})
    return buf.getvalue()


def json_bytes(obj) -> bytes:
    return (json.dumps(obj, indent=1, sort_keys=False) + "\n").encode()


def ply_bytes(vertices: np.ndarray, faces: np.ndarray, vertex_part: np.ndarray | None = None) -> bytes:
    """Binary little-endian PLY: float32 xyz (+ uchar part) per vertex, uchar/int32 triangles."""
    n_v, n_f = len(vertices), len(faces)
    header = ["ply", "format binary_little_endian 1.0", "comment hmr-studio ground truth, world frame, metres",
              f"element vertex {n_v}", "property float x", "property float y", "property float z"]
    vdtype = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
    if vertex_part is not None:
        header.append("property uchar part")
        vdtype.append(("part", "u1"))
    header += [f"element face {n_f}", "property list uchar int vertex_indices", "end_header"]
    v = np.zeros(n_v, dtype=vdtype)
    v["x"], v["y"], v["z"] = np.asarray(vertices, dtype=np.float64).T
    if vertex_part is not None:
        v["part"] = vertex_part
    f = np.zeros(n_f, dtype=[("n", "u1"), ("i", "<i4", (3,))])
    f["n"], f["i"] = 3, faces
    return ("\n".join(header) + "\n").encode() + v.tobytes() + f.tobytes()


def _flags_dict(names: list[str], points_world: np.ndarray, flags: PointFlags) -> dict:
    return {
        n: {
            "world": [float(x) for x in points_world[i]],
            "uv": [float(flags.uv[i, 0]), float(flags.uv[i, 1])],
            "depth": float(flags.depth[i]),
            "in_frame": bool(flags.in_frame[i]),
            "occluded": bool(flags.occluded[i]),
            "visible": bool(flags.visible[i]),
        }
        for i, n in enumerate(names)
    }


def view_labels(name: str, obs: Observation, joints_world: np.ndarray, keypoints_world: np.ndarray, view_spec: dict) -> dict:
    cam = obs.camera.to_dict()
    return {
        "view": name,
        "image_size": cam["image_size"],
        "K": cam["K"],
        "world_from_camera": cam["world_from_camera"],
        "conventions": "world Z-up metres; camera OpenCV (x right, y down, z forward); pixel centres at integer uv; "
        "depth.npy float32 metres along the optical axis, 0 = no hit",
        "instance_legend": {str(v): k for k, v in INSTANCE_IDS.items()},
        "parts_legend": {"0": "not human", **{str(v): k for k, v in skeleton.BODY_PART_IDS.items()}},
        "view_spec": view_spec,
        "num_visible_vertices": int(obs.vertex_visibility.sum()),
        "joints": _flags_dict(skeleton.EVAL_JOINT_NAMES, joints_world, obs.joints),
        "keypoints": _flags_dict(skeleton.COCO_KEYPOINT_NAMES, keypoints_world, obs.keypoints),
        "truncated_joints": [n for i, n in enumerate(skeleton.EVAL_JOINT_NAMES) if not obs.joints.in_frame[i]],
    }


def view_complete(view_dir: pathlib.Path) -> bool:
    return all((view_dir / f).is_file() for f in VIEW_FILES)


def write_view(views_dir: pathlib.Path, name: str, obs: Observation, labels: dict) -> pathlib.Path:
    """Write one view folder atomically (assembled under a unique ``views/.<name>.partial-XXXXXXXX``,
    then renamed; an incomplete folder of the same name, left by an earlier run of this claimed
    output folder, is replaced)."""
    views_dir.mkdir(parents=True, exist_ok=True)
    files = {
        "rgb.png": png_bytes(obs.rgb),
        "depth.npy": npy_bytes(obs.gt.depth.astype(np.float32)),
        "instance.png": png_bytes(obs.gt.instance.astype(np.uint8)),
        "parts.png": png_bytes(obs.gt.parts.astype(np.uint8)),
        "vertex_visibility.npy": npy_bytes(obs.vertex_visibility.astype(bool)),
        "labels.json": json_bytes(labels),
    }
    return atomic_write_dir(views_dir / name, files)
