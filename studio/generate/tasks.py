"""What travels between the driver and the workers (picklable, no bpy): one task per sample, one
result per sample with its files as bytes (the driver writes them, so a worker that dies leaves
nothing on disk)."""
from __future__ import annotations

import dataclasses

from studio.generate.config import GenerateConfig


@dataclasses.dataclass(frozen=True)
class SampleTask:
    """Make sample ``index`` of the dataset ``(config, seed)``; ``threads``: CPU threads of the
    renderer (the output does not depend on it; checked by the tests)."""

    config: GenerateConfig
    seed: int
    index: int
    threads: int = 1


@dataclasses.dataclass
class SampleResult:
    """ok: the sample's files, name -> bytes (``layout.SAMPLE_FILES``); else ``failure``: the
    record for failures.json (index, seed, kind, reason, attempts). ``stats`` are this run's
    measurements (seconds, peak_rss_mb, pid), never written into the dataset."""

    index: int
    ok: bool
    files: dict[str, bytes] = dataclasses.field(default_factory=dict)
    failure: dict | None = None
    stats: dict = dataclasses.field(default_factory=dict)
