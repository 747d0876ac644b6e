"""Session-wide settings of the test suite.

One torch thread, as the evaluation runner and the dataset workers use (``studio.evaluate.run_case``,
``studio.generate.worker.init_worker``): the numbers the accuracy tests pin do not depend on the
machine's core count, and on this shared 2-core machine a second torch thread competing with other
jobs makes the fits several times slower, not faster (the demo: 130 s with two threads under load,
25 s with one). Subprocesses the tests start inherit ``OMP_NUM_THREADS=1``.
"""
from __future__ import annotations

import os

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)


@pytest.fixture(scope="session")
def body_model():
    """One Anny body model for the whole session (building one costs seconds and ~0.5 GB)."""
    from pipeline.body.model import BodyModel

    return BodyModel()


@pytest.fixture(scope="session")
def mediapipe():
    """The ``blazepose`` extra's mediapipe. Skips the test where it is not installed, except in CI
    (``CI`` set, as ``.ci/run`` runs): there the set-up installs it, and its absence is a failure."""
    if os.environ.get("CI"):
        import mediapipe as mp

        return mp
    return pytest.importorskip("mediapipe")
