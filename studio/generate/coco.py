"""COCO keypoints annotations: one per sample (``coco.json`` in its folder), assembled into
``DIR/annotations/person_keypoints.json`` (loads in pycocotools; ``COCOeval(..., "keypoints")`` runs on it).

Per image one person (``category_id`` 1). Ids: image id = annotation id = sample index + 1.
``keypoints``: the 17 COCO keypoints in COCO order as ``[x, y, v]`` triples, x, y in pixels with
pixel centres at integer coordinates (docs/conventions.md; as in COCO); ``v`` = 0 not labelled
(outside the image or behind the camera; x = y = 0), 1 labelled but occluded, 2 visible.
``segmentation``: the person's visible pixels (``instance.png`` == 1) as compressed RLE;
``bbox`` [x, y, w, h] and ``area`` of that mask (pycocotools' ``toBbox``/``area``: pixel u spans
[u, u + 1)). Extra keys: ``bbox_amodal`` (the whole body's pixels inside the image, as if no
occluder stood in front), ``truncation``, ``occlusion`` (see :mod:`studio.generate.worker`),
``sample``, ``preset``, ``support``, ``occluders`` (which are present).
"""
from __future__ import annotations

import numpy as np

from pipeline.body import skeleton

# COCO's person skeleton, 1-based keypoint index pairs (as in person_keypoints_*.json)
COCO_SKELETON = [[16, 14], [14, 12], [17, 15], [15, 13], [12, 13], [6, 12], [7, 13], [6, 7], [6, 8], [7, 9],
                 [8, 10], [9, 11], [2, 3], [1, 2], [1, 3], [2, 4], [3, 5], [4, 6], [5, 7]]
CATEGORY = {"id": 1, "name": "person", "supercategory": "person",
            "keypoints": list(skeleton.COCO_KEYPOINT_NAMES), "skeleton": COCO_SKELETON}


def visibility(in_frame: np.ndarray, occluded: np.ndarray) -> np.ndarray:
    """(17,) uint8 COCO visibility: 0 outside the image, 1 in it but occluded, 2 visible."""
    in_frame = np.asarray(in_frame, bool)
    return np.where(~in_frame, 0, np.where(np.asarray(occluded, bool), 1, 2)).astype(np.uint8)


def mask_rle(mask: np.ndarray) -> dict:
    """Compressed RLE (JSON-ready: counts as str) of a (H, W) bool mask."""
    from pycocotools import mask as mask_util

    rle = mask_util.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(rle["size"][0]), int(rle["size"][1])], "counts": rle["counts"].decode("ascii")}


def rle_bbox_area(rle: dict) -> tuple[list[float], float]:
    from pycocotools import mask as mask_util

    r = {"size": rle["size"], "counts": rle["counts"].encode("ascii")}
    return [float(x) for x in mask_util.toBbox(r)], float(mask_util.area(r))


def sample_annotation(index: int, file_name: str, width: int, height: int, uv: np.ndarray, vis: np.ndarray,
                      mask: np.ndarray, amodal: np.ndarray, extra: dict) -> dict:
    """The sample's ``{"image": ..., "annotation": ...}`` (its ``coco.json``).

    uv (17, 2) keypoints [px]; vis (17,) COCO visibility; mask / amodal (H, W) bool."""
    kps = []
    for (x, y), v in zip(np.asarray(uv, np.float64), vis):
        kps += [0.0, 0.0, 0] if v == 0 else [round(float(x), 3), round(float(y), 3), int(v)]
    rle = mask_rle(mask)
    bbox, area = rle_bbox_area(rle)
    amodal_bbox, _ = rle_bbox_area(mask_rle(amodal))
    ann = {"id": index + 1, "image_id": index + 1, "category_id": 1, "iscrowd": 0, "keypoints": kps,
           "num_keypoints": int(np.count_nonzero(vis)), "bbox": bbox, "area": area, "segmentation": rle,
           "bbox_amodal": amodal_bbox, **extra}
    img = {"id": index + 1, "file_name": file_name, "width": int(width), "height": int(height)}
    return {"image": img, "annotation": ann}


def build_coco(fragments: list[dict], info: dict) -> dict:
    """The dataset's COCO keypoints dict from the samples' fragments (sorted by sample index)."""
    frags = sorted(fragments, key=lambda f: f["image"]["id"])
    return {
        "info": info,
        "licenses": [],
        "images": [f["image"] for f in frags],
        "annotations": [f["annotation"] for f in frags],
        "categories": [CATEGORY],
    }
