"""The ``hmr-studio generate`` subcommand: argument checks, then :func:`studio.generate.run.generate`.

Bad input (--num, --seed, --workers, --shard, --engine, --address, the config file, an --out
folder holding another dataset or foreign files, a sample folder of another dataset, an --out in
use by another run) is one line naming the flag or file, the key and the value, exit code 2, and
nothing is written. A run in which samples failed exits with code 1, its last line saying how
many; a failure to write (a full disk) is one line naming the path, exit code 1 (``studio.cli``).
Blender starts only in the worker processes, after the checks.
"""
from __future__ import annotations

import argparse
import dataclasses
import pathlib
import re
import sys

EXIT_BAD_INPUT = 2
EXIT_FAILED = 1


class UsageError(ValueError):
    pass


def add_parser(sub) -> argparse.ArgumentParser:
    """Register ``generate`` on the CLI's subparsers."""
    g = sub.add_parser("generate", help="make a close-range occlusion dataset (COCO keypoints, labels.npz, card)",
                       description="Make N samples (RGB, depth, masks, visibility, LiDAR, exact labels) into DIR; "
                                   "rerunning resumes. See docs/generate.md.")
    g.add_argument("--out", required=True, metavar="DIR", help="dataset folder (rerunning the command resumes it)")
    g.add_argument("--num", required=True, metavar="N", help="number of samples (indices 0..N-1)")
    g.add_argument("--config", default=None, metavar="FILE", help="YAML config merged over the defaults")
    g.add_argument("--seed", default="0", metavar="S", help="dataset seed (default 0)")
    g.add_argument("--workers", default=None, metavar="K",
                   help="worker processes (local, default 1) or concurrent tasks (ray, default: the cluster's CPUs)")
    g.add_argument("--engine", default="local", metavar="local|ray", help="local process pool (default) or Ray tasks")
    g.add_argument("--address", default=None, metavar="ADDR", help="a running Ray cluster (with --engine ray)")
    g.add_argument("--shard", default=None, metavar="I/M", help="make only the indices i with i %% M == I (0 <= I < M)")
    g.add_argument("--max-samples-per-worker", default=None, metavar="N",
                   help="restart a worker process after N samples (bounds bpy's memory growth; default 25, "
                        "500 with --no-rgb)")
    g.add_argument("--merge", action="store_true",
                   help="make nothing: rebuild the dataset files over the sample folders present (after shards)")
    g.add_argument("--no-rgb", action="store_true",
                   help="render-free: every ground-truth file but no rgb.png, no Blender but a blanket's cloth "
                        "(the config's sensors.rgb: false; camera.views_per_scene > 1 simulates a cloth once per scene)")
    g.add_argument("--no-progress", action="store_true", help="no progress line")
    g.set_defaults(func=cmd_generate)
    return g


def _int(flag: str, text, lo: int) -> int:
    try:
        v = int(str(text).strip())
    except ValueError:
        raise UsageError(f"{flag}: must be an integer >= {lo} (got {text!r})") from None
    if v < lo:
        raise UsageError(f"{flag}: must be an integer >= {lo} (got {text!r})")
    return v


def parse_shard(text: str | None) -> tuple[int, int]:
    """``I/M`` -> (I, M) with 0 <= I < M."""
    if text is None:
        return (0, 1)
    m = re.fullmatch(r"\s*(\d+)\s*/\s*(\d+)\s*", text)
    if not m:
        raise UsageError(f"--shard: expected I/M with integers 0 <= I < M, e.g. 0/4 (got {text!r})")
    i, n = int(m.group(1)), int(m.group(2))
    if n < 1 or i >= n:
        raise UsageError(f"--shard: expected I/M with integers 0 <= I < M, e.g. 0/4 (got {text!r})")
    return (i, n)


def options_from_args(args):
    """Validated :class:`GenerateOptions` (raises UsageError, SpecError or OutputDirError, one line each)."""
    from studio.generate.config import load_config
    from studio.generate.run import GenerateOptions

    num = _int("--num", args.num, 1)
    if num > 10**8:
        raise UsageError(f"--num: at most 100000000 samples (8-digit sample folders) (got {args.num!r})")
    seed = _int("--seed", args.seed, 0)
    if seed >= 2**63:
        raise UsageError(f"--seed: must be < 2**63 (got {args.seed!r})")
    workers = None if args.workers is None else _int("--workers", args.workers, 1)
    shard = parse_shard(args.shard)
    if args.engine not in ("local", "ray"):
        raise UsageError(f"--engine: must be local or ray (got {args.engine!r})")
    if args.address is not None and args.engine != "ray":
        raise UsageError(f"--address: needs --engine ray (got {args.address!r})")
    per_worker = None if args.max_samples_per_worker is None else \
        _int("--max-samples-per-worker", args.max_samples_per_worker, 1)
    cfg = load_config(args.config)
    if getattr(args, "no_rgb", False):
        cfg = dataclasses.replace(cfg, sensors=dataclasses.replace(cfg.sensors, rgb=False))
    if args.engine == "ray" and not args.merge:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise UsageError("--engine: ray is not installed; pip install 'hmr-studio[ray]' (got 'ray')") from None
    from pipeline.files import output_path

    out = output_path(args.out)  # "" would be the current folder: refused as every command refuses it
    return GenerateOptions(out=out, num=num, config=cfg, seed=seed, workers=workers,
                           engine=args.engine, address=args.address, shard=shard, max_samples_per_worker=per_worker,
                           merge_only=bool(args.merge), progress=not args.no_progress)


def cmd_generate(args) -> int:
    from pipeline.files import OutputDirError
    from pipeline.scene.spec import SpecError
    from studio.generate import layout

    try:
        opts = options_from_args(args)
        claim = layout.claim_dataset(opts.out, opts.config, opts.seed, opts.shard, opts.merge_only)
    except (SpecError, UsageError, OutputDirError) as e:
        print(f"hmr-studio: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT

    from studio.generate.run import generate

    with claim:
        try:
            report = generate(opts, claim=claim)
        except SpecError as e:  # a sample folder of another dataset: nothing made or rebuilt
            print(f"hmr-studio: error: {e}", file=sys.stderr)
            return EXIT_BAD_INPUT
    s = report.summary
    if not opts.merge_only:
        peak = f", peak worker memory {report.peak_rss_mb:.0f} MB" if report.stats else ""
        print(f"generate: made {report.made}, failed {report.failed}, skipped {report.skipped} in "
              f"{report.engine_seconds:.1f} s ({report.rate:.3f} samples/s{peak})")
    print(f"generate: dataset {opts.out}: {len(s.complete)}/{s.num} samples complete, {len(s.failed)} failed, "
          f"{len(s.missing)} not made; wrote annotations/person_keypoints.json, labels.npz, failures.json, README.md")
    if s.damaged and opts.merge_only:
        i = min(s.damaged)
        print(f"hmr-studio: error: generate --merge: {len(s.damaged)} damaged sample folders left out (first: "
              f"{layout.sample_dir(opts.out, i)}: {s.damaged[i]}); rerun without --merge to make them again",
              file=sys.stderr)
        return EXIT_FAILED
    if s.failed:
        print(f"hmr-studio: error: generate: {len(s.failed)} of {s.num} samples failed (reasons in "
              f"{pathlib.Path(opts.out) / 'failures.json'})", file=sys.stderr)
        return EXIT_FAILED
    return 0
