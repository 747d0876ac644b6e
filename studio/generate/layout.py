"""The dataset folder on disk: atomic sample folders, failure records, the dataset's identity.

Layout (docs/generate.md)::

    DIR/generate.yaml                 identity: format, seed, the full config (checked on resume); written first
    DIR/samples/<index:08d>/          one sample (SAMPLE_FILES; touch.json when touches are on) and its
                                      manifest.json (written last: names, sizes, sha256, seed, config digest)
    DIR/failures/<index:08d>.json     a sample that failed every attempt (rebuilt into failures.json)
    DIR/annotations/person_keypoints.json, DIR/labels.npz, DIR/failures.json, DIR/README.md,
    DIR/card/{contact_sheet.png, histograms.png}      dataset files, rebuilt from the above

A sample folder is assembled as ``samples/.<index>.partial-<host>-<pid>-XXXXXXXX`` (every file
fsynced, ``manifest.json`` last) and renamed when complete. Completion is what the manifest says,
not the folder's name: :func:`check_sample` verifies every listed file's size and sha256 and that
the sample belongs to this dataset (seed and config digest), so a sample damaged by a partial copy
(how shards are collected) is made again on resume and left out by ``--merge``, and a sample of
another dataset is refused. Every file is byte-for-byte a function of ``(config, seed, index)``:
PNG by OpenCV, ``.npy`` by numpy, ``.npz`` written here with fixed zip timestamps, JSON with a
fixed key order.

The folder itself is claimed through :func:`pipeline.files.claim_output_dir` (:func:`claim_dataset`):
``generate.yaml`` is its identity marker, and a run holds the folder's lock (shards of one
dataset may share a folder: each holds a shared lock on it and an exclusive one on its shard).
"""
from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import math
import os
import pathlib
import re
import shutil
import socket
import tempfile
import zipfile

import numpy as np

from pipeline.scene.spec import SpecError
from pipeline.files import (OutputDir, OutputDirError, atomic_write_bytes, atomic_write_dir, check_output_dir,
                            claim_output_dir, counts_as_empty, partial_prefix, partial_target)
from studio.generate.config import CONFIG_FORMAT, GenerateConfig, config_dict, config_digest

SAMPLES_DIR = "samples"
FAILURES_DIR = "failures"
IDENTITY_FILE = "generate.yaml"
SAMPLE_FILES = ("rgb.png", "depth.npy", "instance.png", "parts.png", "vertex_visibility.npy", "lidar.npz",
                "gt.npz", "labels.json", "coco.json")
RGB_FILE = "rgb.png"  # not written by a render-free dataset (sensors.rgb: false)
MANIFEST_FILE = "manifest.json"
MANIFEST_FORMAT = 1
_MANIFEST_MAX_BYTES = 1 << 20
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


def manifest_bytes(files: dict[str, bytes], index: int, seed: int, digest: str) -> bytes:
    """The sample's ``manifest.json``: every file's size and sha256, the index, the dataset seed and
    config digest (deterministic bytes)."""
    listing = {name: {"size": len(files[name]), "sha256": hashlib.sha256(files[name]).hexdigest()}
               for name in sorted(files)}
    rec = {"format": MANIFEST_FORMAT, "index": int(index), "seed": int(seed), "config_digest": digest,
           "files": listing}
    if RGB_FILE not in files:  # a render-free sample (sensors.rgb: false) says so
        rec["rgb"] = False
    return json_bytes(rec)


@dataclasses.dataclass(frozen=True)
class SampleCheck:
    """What :func:`check_sample` found: ``state`` "complete", "damaged" (made again on resume,
    left out by --merge) or "foreign" (a sample of another dataset: refused); ``reason`` one line;
    ``seed`` and ``digest`` from a foreign manifest."""

    index: int
    state: str
    reason: str = ""
    seed: object = None
    digest: object = None


def _sha256(path: pathlib.Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def check_sample(root: pathlib.Path, index: int, digest: str, hashes: bool = True) -> SampleCheck:
    """Verify ``samples/<index>/`` against its manifest: it belongs to the dataset of config digest
    ``digest`` and every listed file (all of SAMPLE_FILES among them) has its size and, with
    ``hashes``, its sha256."""
    d = sample_dir(root, index)
    m = d / MANIFEST_FILE

    def damaged(reason: str) -> SampleCheck:
        return SampleCheck(index, "damaged", reason)

    if d.is_symlink() or not d.is_dir():
        return damaged("not a folder")
    try:
        with open(m, "rb") as f:
            raw = f.read(_MANIFEST_MAX_BYTES + 1)
        rec = json.loads(raw.decode("utf-8")) if len(raw) <= _MANIFEST_MAX_BYTES else None
    except FileNotFoundError:
        return damaged(f"no {MANIFEST_FILE} (a partial copy, or made before manifests)")
    except (OSError, ValueError) as e:
        return damaged(f"{MANIFEST_FILE} unreadable ({type(e).__name__})")
    if not isinstance(rec, dict) or not isinstance(rec.get("files"), dict):
        return damaged(f"{MANIFEST_FILE} is not a manifest")
    if rec.get("config_digest") != digest:
        return SampleCheck(index, "foreign", "made for another dataset", rec.get("seed"), rec.get("config_digest"))
    if rec.get("index") != index:
        return damaged(f"{MANIFEST_FILE} is sample {rec.get('index')!r}'s")
    files = rec["files"]
    required = SAMPLE_FILES if rec.get("rgb", True) is not False else tuple(f for f in SAMPLE_FILES if f != RGB_FILE)
    missing = [f for f in required if f not in files]
    if missing:
        return damaged(f"{MANIFEST_FILE} lists no {missing[0]}")
    for name, want in sorted(files.items()):
        p = d / str(name)
        if not isinstance(want, dict) or partial_target(str(name)) is not None or "/" in str(name):
            return damaged(f"{MANIFEST_FILE}: bad entry {str(name)[:40]!r}")
        try:
            size = os.stat(p, follow_symlinks=False).st_size if p.is_file() and not p.is_symlink() else None
        except OSError:
            size = None
        if size is None:
            return damaged(f"{name} is missing")
        if size != want.get("size"):
            return damaged(f"{name} has {size} bytes, the manifest says {want.get('size')}")
        if hashes:
            try:
                ok = _sha256(p) == want.get("sha256")
            except OSError as e:
                return damaged(f"{name} unreadable ({e.strerror or e})")
            if not ok:
                return damaged(f"{name} does not match its sha256")
    return SampleCheck(index, "complete")


def sample_complete(root: pathlib.Path, index: int, digest: str, hashes: bool = True) -> bool:
    """Whether ``samples/<index>/`` is a whole sample of the dataset ``digest`` (:func:`check_sample`)."""
    return check_sample(root, index, digest, hashes).state == "complete"


@dataclasses.dataclass(frozen=True)
class SampleScan:
    """The sample folders present: complete indices, damaged ones (index -> reason) and foreign
    ones (index -> :class:`SampleCheck`)."""

    complete: frozenset
    damaged: dict
    foreign: dict


def sample_names(root: pathlib.Path) -> set[int]:
    """Indices of the folders named like samples (complete or not: see :func:`scan_samples`)."""
    d = pathlib.Path(root) / SAMPLES_DIR
    if not d.is_dir():
        return set()
    return {int(e.name) for e in os.scandir(d) if _NAME.match(e.name)}


def scan_samples(root: pathlib.Path, digest: str, verified=frozenset(), below: int | None = None) -> SampleScan:
    """Check every sample folder (index < ``below``) against its manifest; ``verified``: indices
    this process wrote or verified already (not hashed again)."""
    complete, damaged, foreign = set(), {}, {}
    for i in sorted(sample_names(root)):
        if below is not None and i >= below:
            continue
        if i in verified and sample_dir(root, i).is_dir():
            complete.add(i)
            continue
        c = check_sample(root, i, digest)
        if c.state == "complete":
            complete.add(i)
        elif c.state == "foreign":
            foreign[i] = c
        else:
            damaged[i] = c.reason
    return SampleScan(frozenset(complete), damaged, foreign)


def foreign_error(root: pathlib.Path, scan: SampleScan, seed: int, flag: str = "--out") -> SpecError:
    """One line for the foreign samples of ``scan``."""
    i = min(scan.foreign)
    c = scan.foreign[i]
    more = f" (and {len(scan.foreign) - 1} more)" if len(scan.foreign) > 1 else ""
    return SpecError(f"{flag}: {sample_dir(root, i)} belongs to another dataset (seed {c.seed!r}, config digest "
                     f"{str(c.digest)[:12]}...){more}; this dataset is seed {seed}: remove it or merge it into its own "
                     f"dataset (got {SAMPLES_DIR}/{sample_name(i)})")


def _discard(folder: pathlib.Path) -> None:
    """Remove a damaged sample folder of our own dataset: renamed to a partial name first (one step),
    so a kill leaves only a partial folder that the next run removes."""
    if folder.is_symlink() or not folder.is_dir():
        folder.unlink()
        return
    trash = pathlib.Path(tempfile.mkdtemp(prefix=partial_prefix(folder.name, "discard-"), dir=folder.parent))
    os.replace(folder, trash)
    shutil.rmtree(trash, ignore_errors=True)


def write_sample(root: pathlib.Path, index: int, files: dict[str, bytes], seed: int, digest: str) -> pathlib.Path:
    """Write sample ``index``'s files as one folder, atomically (temporary folder, then rename), with
    its manifest (``seed``, ``digest``: the dataset's) written last. A damaged folder of the same
    index (it does not verify) is replaced; a complete one is kept (a concurrent shard that wrote
    the same, identical sample first wins)."""
    samples = pathlib.Path(root) / SAMPLES_DIR
    samples.mkdir(parents=True, exist_ok=True)
    final = samples / sample_name(index)
    files = {k: v for k, v in files.items() if k != MANIFEST_FILE}
    files[MANIFEST_FILE] = manifest_bytes(files, index, int(seed), digest)  # last
    if os.path.lexists(final) and not sample_complete(root, index, digest):
        _discard(final)
    atomic_write_dir(final, files, exists="keep", tag=f"{socket.gethostname()}-{os.getpid()}-")
    failure = pathlib.Path(root) / FAILURES_DIR / f"{sample_name(index)}.json"
    if failure.exists():  # an earlier run's crash record of this sample
        failure.unlink()
    return final


def write_failure(root: pathlib.Path, index: int, record: dict) -> None:
    d = pathlib.Path(root) / FAILURES_DIR
    d.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(d / f"{sample_name(index)}.json", json_bytes(record))


def completed(root: pathlib.Path, digest: str | None = None) -> set[int]:
    """Indices of the complete sample folders in ``root``: verified against their manifests when
    ``digest`` (the dataset's config digest) is given, else by name alone."""
    if digest is None:
        return sample_names(root)
    return set(scan_samples(root, digest).complete)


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


def clean_partials(claim: OutputDir, mine) -> int:
    """Remove what a killed run left in the claimed dataset folder: partial sample folders and
    failure records of the indices ``mine(index)`` selects (another shard's in a shared DIR are
    left alone) and, when the claim is exclusive, the dataset files' temporary files. Only names
    the writers of this module make are touched. Returns how many."""
    root = claim.path

    def ours(target: str) -> bool:
        m = re.match(r"^(\d{8})(?:\.json)?$", target)
        return bool(m) and mine(int(m.group(1)))

    n = claim.remove_partials(root / SAMPLES_DIR, ours) if (root / SAMPLES_DIR).is_dir() else 0
    n += claim.remove_partials(root / FAILURES_DIR, ours) if (root / FAILURES_DIR).is_dir() else 0
    if claim.exclusive:
        from studio.generate import dataset_files

        tops = {pathlib.PurePath(f).name: pathlib.PurePath(f).parent for f in dataset_files.DATASET_FILES}
        for parent in sorted(set(tops.values())):
            folder = root / parent
            if folder.is_dir():
                n += claim.remove_partials(folder, lambda t, parent=parent: tops.get(t) == parent)
    return n


def identity(cfg: GenerateConfig, seed: int) -> dict:
    return {"format": CONFIG_FORMAT, "seed": int(seed), "digest": config_digest(cfg, seed), "config": config_dict(cfg)}


def identity_bytes(cfg: GenerateConfig, seed: int) -> bytes:
    """``generate.yaml``'s content (deterministic)."""
    import yaml

    text = "# hmr-studio generate: this dataset's identity (format, seed, full config). Do not edit:\n" \
           "# a rerun into this folder resumes only with the same config and seed.\n"
    text += yaml.safe_dump(identity(cfg, seed), sort_keys=False, default_flow_style=None)
    return text.encode()


def _identity_check(root: pathlib.Path, cfg: GenerateConfig, seed: int):
    def check(path: pathlib.Path) -> None:
        from pipeline.parsing import parse_yaml, read_text

        try:
            old = parse_yaml(read_text(path), str(path))  # bounded
        except SpecError:
            old = None
        want = identity(cfg, seed)
        if not isinstance(old, dict) or str(old.get("digest")) != want["digest"]:
            seed_old = old.get("seed") if isinstance(old, dict) else None
            diff = _first_difference(old.get("config") if isinstance(old, dict) else None, want["config"], "")
            where = "" if diff is None or seed_old != seed else \
                f"; first differing setting {diff[0]}: {diff[1]!r} there, {diff[2]!r} here"
            raise SpecError(f"--out: {root} holds a dataset of another config or seed ({path}: seed {seed_old!r}{where}); "
                            f"rerun with that config and seed to resume, or use another --out (got seed {seed})")
    return check


def _first_difference(old, new, key: str):
    """(dotted key, old value, new value) of the first setting where two config mappings differ, or
    None (equal, or ``old`` not a mapping)."""
    if not isinstance(old, dict) or not isinstance(new, dict):
        return None if old == new or not key else (key, old, new)
    for k in list(new) + [k for k in old if k not in new]:
        sub = f"{key}.{k}" if key else str(k)
        if k not in old or k not in new:
            return (sub, old.get(k), new.get(k))
        if isinstance(old[k], dict) and isinstance(new[k], dict):
            d = _first_difference(old[k], new[k], sub)
            if d is not None:
                return d
        elif old[k] != new[k]:
            return (sub, old[k], new[k])
    return None


def claim_dataset(root: pathlib.Path, cfg: GenerateConfig, seed: int, shard: tuple[int, int] = (0, 1),
                  merge: bool = False) -> OutputDir:
    """Claim ``root`` for a run of the dataset ``(cfg, seed)``: ``generate.yaml`` is the identity
    marker (written first; another dataset's folder or a non-empty folder without one is refused,
    SpecError / OutputDirError, one line); the run holds the folder's lock, shared with the other
    shards of a sharded run (``shard`` I/M with M > 1, each shard exclusive), exclusive otherwise and
    for ``merge``. Raises ``OutputDirBusy`` when another run holds it."""
    i, m = shard
    sharded = m > 1 and not merge
    root_path = pathlib.Path(root)
    if merge and not (root_path / IDENTITY_FILE).is_file():
        # --merge makes nothing: a folder that holds no dataset (a mistyped path) is not made one
        if not root_path.exists():
            raise OutputDirError(f"--out: {root_path} does not exist; --merge rebuilds the files of an existing "
                                 "dataset folder and makes nothing")
        if root_path.is_dir() and counts_as_empty(root_path, IDENTITY_FILE):
            raise OutputDirError(f"--out: {root_path} holds no dataset (no {IDENTITY_FILE}); --merge rebuilds the "
                                 "files of an existing dataset folder and makes nothing")
    return claim_output_dir(root, "generate", marker=IDENTITY_FILE, check=_identity_check(pathlib.Path(root), cfg, seed),
                            content=identity_bytes(cfg, seed), describe="a dataset folder", shared=sharded,
                            sublock=f"shard-{i}-of-{m}" if sharded else None)


def check_identity(root: pathlib.Path, cfg: GenerateConfig, seed: int) -> bool:
    """True if ``root`` holds a dataset of this config and seed, False if it holds none yet.
    Raises SpecError or OutputDirError (one line) if it holds another dataset or foreign files,
    or is not a folder. Touches nothing."""
    root = check_output_dir(root, "generate", marker=IDENTITY_FILE, check=_identity_check(pathlib.Path(root), cfg, seed),
                            describe="a dataset folder")
    return (root / IDENTITY_FILE).is_file()


def write_identity(root: pathlib.Path, cfg: GenerateConfig, seed: int) -> None:
    root = pathlib.Path(root)
    root.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(root / IDENTITY_FILE, identity_bytes(cfg, seed))
