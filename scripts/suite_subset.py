"""`hmr-studio` with an evaluate suite filtered to chosen case indices (for paired subset runs).

    SEL=0:160:2 PYTHONPATH=. .venv/bin/python scripts/suite_subset.py evaluate robot --workers 2 --out DIR
    SEL=0,4,11 PYTHONPATH=. .venv/bin/python scripts/suite_subset.py evaluate occlusion --cases 400 --out DIR

SEL: "a:b:k" (range(a, b, k)) or a comma list; EXCL: a comma list to leave out. The run folder is an
ordinary one: the plain command later grows it to the whole suite (and aggregates every record in it).
"""
import os
import sys

import studio.evaluate as ev


def _indices(sel: str) -> set[int]:
    if ":" in sel:
        a, b, k = (int(v) for v in sel.split(":"))
        return set(range(a, b, k))
    return {int(v) for v in sel.split(",") if v}


# at import (not only under __main__): worker processes that re-import this module see the same filter
if "SEL" in os.environ:
    _keep = _indices(os.environ["SEL"]) - _indices(os.environ.get("EXCL", ""))
    _orig = ev.RunConfig.indices.fget
    ev.RunConfig.indices = property(lambda self: [i for i in _orig(self) if i in _keep])

if __name__ == "__main__":
    if "SEL" not in os.environ:
        sys.exit("scripts/suite_subset.py: set SEL (\"a:b:k\" or a comma list of case indices)")
    from studio import cli

    sys.exit(cli.main(sys.argv[1:]))
