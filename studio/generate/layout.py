"""The dataset folder on disk: atomic sample folders, failure records, the dataset's identity.

Layout (docs/generate.md)::

    DIR/generate.yaml                 identity: format, seed, the full config (checked on resume)
    DIR/samples/<index:08d>/          one complete sample (SAMPLE_FILES; touch.json when touches are on)
    DIR/failures/<index:08d>.json     a sample that failed every attempt (rebuilt into failures.json)
    DIR/annotations/person_keypoints.json, DIR/labels.npz, DIR/failures.json, DIR/README.md,
    DIR/card/{contact_sheet.png, histograms.png}      dataset files, rebuilt from the above

A sample folder is assembled as ``samples/.<index>.partial-<host>-<pid>`` (every file fsynced) and
renamed when complete: a folder named ``<index:08d>`` is always whole. Every file is byte-for-byte
a function of ``(config, seed, index)``: PNG by OpenCV, ``.npy`` by numpy, ``.npz`` written here
with fixed zip timestamps, JSON with a fixed key order.
"""
from __future__ import annotations

import io
import json
import math
import os
import pathlib
import re
import shutil
import socket
import zipfile

import numpy as np

from pipeline.scene.spec import SpecError
from pipeline.files import atomic_write_bytes, atomic_write_dir
from studio.generate.config import CONFIG_FORMAT, GenerateConfig, config_dict, config_digest

SAMPLES_DIR = "samples"
FAILURES_DIR = "failures"
IDENTITY_FILE = "generate.yaml"
SAMPLE_FILES = ("rgb.png", "depth.npy", "instance.png", "parts.png", "vertex_visibility.npy", "lidar.npz",
                "gt.npz", "labels.json", "coco.json")
_NAME = re.compile(r"^\d{8}$")
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def sample_name(index: int) -> str:
    return f"{int(index):08d}"


def sample_dir(root: pathlib.Path, index: int) -> pathlib.Path:
    return pathlib.Path(root) / SAMPLES_DIR / sample_name(index)


def npz_bytes(arrays: dict[str, np.ndarray]) -> bytes:
    """A compressed ``.npz`` (loads with ``numpy.load``) whose bytes depend on the arrays only
    (numpy's own writer stamps the current time into the zip)."""
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", compression=zipfile.ZIP_DEFLATED) as zf:
        for name in arrays:
            a = np.asarray(arrays[name])
            if a.dtype == object:
                raise TypeError(f"npz_bytes: {name} is an object array")
            b = io.BytesIO()
            np.lib.format.write_array(b, a, allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=_ZIP_DATE)
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            zf.writestr(info, b.getvalue())
    return buf.getvalue()


def npy_bytes(array: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, array, allow_pickle=False)
    return buf.getvalue()


def clean_json(obj):
    """JSON-ready data: numpy scalars/arrays to Python, NaN and inf to None (strict JSON)."""
    if isinstance(obj, dict):
        return {str(k): clean_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [clean_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return clean_json(obj.tolist())
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    return obj


def json_bytes(obj, indent: int | None = 1) -> bytes:
    return (json.dumps(clean_json(obj), indent=indent, allow_nan=False) + "\n").encode()


def _partial_prefix(index: int) -> str:
    return f".{sample_name(index)}.partial-"


def write_sample(root: pathlib.Path, index: int, files: dict[str, bytes]) -> pathlib.Path:
    """Write sample ``index``'s files as one folder, atomically (temporary folder, then rename)."""
    samples = pathlib.Path(root) / SAMPLES_DIR
    samples.mkdir(parents=True, exist_ok=True)
    final = samples / sample_name(index)
    # a concurrent shard that wrote the same (identical) sample first wins
    atomic_write_dir(final, files, tmp=samples / f"{_partial_prefix(index)}{socket.gethostname()}-{os.getpid()}",
                     exists="keep")
    failure = pathlib.Path(root) / FAILURES_DIR / f"{sample_name(index)}.json"
    if failure.exists():  # an earlier run's crash record of this sample
        failure.unlink()
    return final


def write_failure(root: pathlib.Path, index: int, record: dict) -> None:
    d = pathlib.Path(root) / FAILURES_DIR
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(d / f"{sample_name(index)}.json", json_bytes(record))


def completed(root: pathlib.Path) -> set[int]:
    """Indices of the complete sample folders in ``root``."""
    d = pathlib.Path(root) / SAMPLES_DIR
    if not d.is_dir():
        return set()
    return {int(e.name) for e in os.scandir(d) if e.is_dir() and _NAME.match(e.name)}


def failures(root: pathlib.Path) -> dict[int, dict]:
    """index -> failure record of the samples recorded as failed."""
    d = pathlib.Path(root) / FAILURES_DIR
    out = {}
    if d.is_dir():
        for e in os.scandir(d):
            stem = e.name[:-5] if e.name.endswith(".json") else ""
            if _NAME.match(stem):
                try:
                    out[int(stem)] = json.loads(pathlib.Path(e.path).read_text())
                except (OSError, ValueError):
                    continue  # unreadable: treated as not recorded (the sample is made again)
    return out


def clean_partials(root: pathlib.Path, mine) -> int:
    """Remove the partial folders that a killed run left for the indices ``mine(index)`` selects
    (another shard's partial folders in a shared DIR are left alone). Returns how many."""
    d = pathlib.Path(root) / SAMPLES_DIR
    n = 0
    if d.is_dir():
        for e in os.scandir(d):
            m = re.match(r"^\.(\d{8})\.partial-", e.name)
            if m and mine(int(m.group(1))):
                shutil.rmtree(e.path, ignore_errors=True)
                n += 1
    return n


def identity(cfg: GenerateConfig, seed: int) -> dict:
    return {"format": CONFIG_FORMAT, "seed": int(seed), "digest": config_digest(cfg, seed), "config": config_dict(cfg)}


def check_identity(root: pathlib.Path, cfg: GenerateConfig, seed: int) -> bool:
    """True if ``root`` holds a dataset of this config and seed, False if it holds none yet.
    Raises SpecError (one line) if it holds another dataset or foreign files."""
    import yaml

    root = pathlib.Path(root)
    path = root / IDENTITY_FILE
    if path.is_file():
        try:
            old = yaml.safe_load(path.read_text())
        except yaml.YAMLError:
            old = None
        want = identity(cfg, seed)
        if not isinstance(old, dict) or old.get("digest") != want["digest"]:
            seed_old = old.get("seed") if isinstance(old, dict) else None
            raise SpecError(f"--out: {root} holds a dataset of another config or seed ({path}: seed {seed_old}); "
                            f"rerun with that config and seed to resume, or use another --out (got seed {seed})")
        return True
    if root.exists() and (not root.is_dir() or any(root.iterdir())):
        raise SpecError(f"--out: {root} exists and is not a dataset folder (no {IDENTITY_FILE}); "
                        f"use an empty or new folder (got {str(root)!r})")
    return False


def write_identity(root: pathlib.Path, cfg: GenerateConfig, seed: int) -> None:
    import yaml

    root = pathlib.Path(root)
    root.mkdir(parents=True, exist_ok=True)
    text = "# hmr-studio generate: this dataset's identity (format, seed, full config). Do not edit:\n" \
           "# a rerun into this folder resumes only with the same config and seed.\n"
    text += yaml.safe_dump(identity(cfg, seed), sort_keys=False, default_flow_style=None)
    atomic_write_bytes(root / IDENTITY_FILE, text.encode())
