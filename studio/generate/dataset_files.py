"""Rebuild the dataset-level files from the sample folders present (no bpy).

Run at the end of every ``generate`` run and by ``generate --merge``: the COCO file, labels.npz,
failures.json and the card describe exactly the complete sample folders with index < ``num`` (a
folder is complete when its manifest verifies, :func:`layout.check_sample`; a damaged one is left
out and reported) and the failure records of the others, in index order. So they are consistent after a resume,
independent of the order in which samples completed, and the same for a dataset made in shards
(each shard's run rebuilds over everything present; ``--merge`` once all shards are in). Each
file is replaced atomically; a kill between two of them leaves each file whole and describing
only complete samples, and the next run rebuilds them all.
"""
from __future__ import annotations

import dataclasses
import json
import pathlib

import cv2
import numpy as np

from pipeline.files import atomic_write_bytes
from studio.generate import card, coco, labels, layout
from studio.generate.config import GenerateConfig, config_digest, dump_config

COCO_FILE = "annotations/person_keypoints.json"
LABELS_FILE = "labels.npz"
FAILURES_FILE = "failures.json"
CARD_FILE = "README.md"
SHEET_FILE = "card/contact_sheet.png"
HIST_FILE = "card/histograms.png"
DATASET_FILES = (COCO_FILE, LABELS_FILE, FAILURES_FILE, CARD_FILE, SHEET_FILE, HIST_FILE)


@dataclasses.dataclass(frozen=True)
class DatasetSummary:
    """What the rebuilt files describe: complete and failed sample indices (< num), and the
    indices below num that have neither yet; ``damaged``: sample folders (< num) that did not
    verify (index -> reason; counted as missing), ``foreign``: those of another dataset (left out)."""

    num: int
    complete: tuple[int, ...]
    failed: tuple[int, ...]
    missing: tuple[int, ...]
    damaged: dict = dataclasses.field(default_factory=dict)
    foreign: tuple[int, ...] = ()


def load_row(root: pathlib.Path, index: int) -> dict:
    d = layout.sample_dir(root, index)
    frag = json.loads((d / "coco.json").read_text())
    with np.load(d / "gt.npz", allow_pickle=False) as z:
        gt = {k: z[k] for k in z.files}
    # the sample's image: rgb.png, or instance.png in a render-free dataset (what its COCO entry names)
    return {"index": index, "imgname": frag["image"]["file_name"],
            "coco": frag, "annotation": frag["annotation"], "gt": gt}


def rebuild(root: pathlib.Path, cfg: GenerateConfig, seed: int, num: int, verified=frozenset(),
            scan: "layout.SampleScan | None" = None) -> DatasetSummary:
    """Write the COCO file, labels.npz, failures.json and the card for samples 0..num-1 present and
    complete. ``verified``: indices already verified or written by this run (not hashed again);
    ``scan``: a scan of the sample folders made just before (else one is made here)."""
    root = pathlib.Path(root)
    if scan is None:
        scan = layout.scan_samples(root, config_digest(cfg, seed), verified, below=num)
    done = sorted(i for i in scan.complete if i < num)
    done_set = set(done)
    failed = {i: r for i, r in sorted(layout.failures(root).items()) if i < num and i not in done_set}
    missing = tuple(i for i in range(num) if i not in done_set and i not in failed)
    rows = [load_row(root, i) for i in done]

    info = {"description": cfg.name, "contributor": "hmr-studio generate", "version": "1", "seed": int(seed),
            "num_requested": int(num), "config_digest": config_digest(cfg, seed),
            "keypoint_coordinates": "pixels, pixel centres at integer coordinates (docs/conventions.md)"}
    (root / "annotations").mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(root / COCO_FILE, layout.json_bytes(coco.build_coco([r["coco"] for r in rows], info), indent=None))
    atomic_write_bytes(root / LABELS_FILE, layout.npz_bytes(labels.build_labels(rows)))
    atomic_write_bytes(root / FAILURES_FILE, layout.json_bytes({"failed": [failed[i] for i in sorted(failed)],
                                                                 "count": len(failed)}))
    (root / "card").mkdir(exist_ok=True)
    sheet = card.contact_sheet(root, rows)
    if sheet is not None:
        ok, buf = cv2.imencode(".png", sheet)
        atomic_write_bytes(root / SHEET_FILE, buf.tobytes())
    trunc = np.array([r["annotation"]["truncation"] for r in rows], np.float64)
    occ = np.array([r["annotation"]["occlusion"] for r in rows], np.float64)
    atomic_write_bytes(root / HIST_FILE, card.histograms_png(trunc, occ))
    text = card.card_text(cfg, seed, num, rows, [failed[i] for i in sorted(failed)], len(missing), dump_config(cfg))
    atomic_write_bytes(root / CARD_FILE, text.encode())
    damaged = {i: r for i, r in sorted(scan.damaged.items()) if i < num}
    return DatasetSummary(num, tuple(done), tuple(sorted(failed)), missing, damaged,
                          tuple(sorted(i for i in scan.foreign if i < num)))
