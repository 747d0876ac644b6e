"""The paper's six findings across the committed suite folders, each as paired differences with 95 %
bootstrap intervals (``pipeline.evaluation.six_findings``), printed as markdown.

    .venv/bin/python scripts/six_findings.py --occlusion results/occlusion-s30 results/occlusion-blazepose-s29 \\
        --robot results/robot-placed-seat results/robot-blazepose-s28 \\
        --standing-aid results/standing-aid-placed --blanket results/blanket-keypoint-views [--json OUT]

Each folder is an ``hmr-studio evaluate`` run; every detector under its ``cases/`` is read (a suite
given the same detector twice is refused). Reads only the per-case records; writes nothing but the
optional ``--json`` file (a new file: an existing one is refused).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from pipeline.evaluation import six_findings as sf  # noqa: E402

PREFIX = {"occlusion": "occ", "robot": "rob", "standing-aid": "aid", "blanket": "bla"}


def load(folder: pathlib.Path, suite: str) -> dict[str, list[dict]]:
    """{detector: records} of one run folder (every detector under ``cases/``)."""
    cases = folder / "cases"
    if not cases.is_dir():
        raise SystemExit(f"{folder}: no cases/ folder (not an evaluate run)")
    out = {}
    for d in sorted(p for p in cases.iterdir() if p.is_dir()):
        recs = []
        for p in sorted(d.glob(f"{PREFIX[suite]}*.json")):
            try:
                recs.append(json.loads(p.read_text()))
            except ValueError as e:
                raise SystemExit(f"{p}: not valid JSON ({e})")
        if recs:
            out[d.name] = recs
    if not out:
        raise SystemExit(f"{folder}: no {suite} records ({PREFIX[suite]}NNNN.json) under cases/")
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    for suite in PREFIX:
        ap.add_argument(f"--{suite}", nargs="+", type=pathlib.Path, default=[], metavar="DIR")
    ap.add_argument("--json", type=pathlib.Path, help="also write the rows here (a new file)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.json is not None and args.json.exists():
        raise SystemExit(f"--json: {args.json} exists; give a new file")
    rows = []
    for suite in PREFIX:
        seen = {}
        for folder in getattr(args, suite.replace("-", "_")):
            for det, recs in load(folder, suite).items():
                if det in seen:
                    raise SystemExit(f"--{suite}: detector {det} in both {seen[det]} and {folder}")
                seen[det] = folder
                rows += sf.occlusion_rows(recs, det, args.seed) if suite == "occlusion" else \
                    sf.episode_rows(recs, suite, det, args.seed)
    if not rows:
        raise SystemExit("give at least one folder (--occlusion, --robot, --standing-aid, --blanket)")
    print(sf.markdown(rows), end="")
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "verdicts": sf.verdicts(rows)}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
