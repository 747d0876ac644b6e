"""The subset runs of sessions 19-20, as they were typed: ``SEL`` / ``EXCL`` become ``evaluate``'s
``--indices`` / ``--exclude`` (session 21), which record the selection in the run's run.json.

    SEL=0:160:2 PYTHONPATH=. .venv/bin/python scripts/suite_subset.py evaluate robot --workers 2 --out DIR
    # is now:  hmr-studio evaluate robot --indices 0:160:2 --workers 2 --out DIR

SEL: "a:b:k" or a comma list of indices and ranges; EXCL: the same, left out. The run folder is an
ordinary one: the plain command later grows it to the whole suite (and aggregates every record in it).
"""
import os
import sys

if __name__ == "__main__":
    if "SEL" not in os.environ and "EXCL" not in os.environ:
        sys.exit("scripts/suite_subset.py: set SEL (\"a:b:k\" or a comma list of case indices) or EXCL; "
                 "or use `hmr-studio evaluate SUITE --indices SPEC [--exclude SPEC]`")
    from studio import cli

    argv = sys.argv[1:]
    if "SEL" in os.environ:
        argv += ["--indices", os.environ["SEL"]]
    if "EXCL" in os.environ:
        argv += ["--exclude", os.environ["EXCL"]]
    sys.exit(cli.main(argv))
