"""The ``generate`` driver: plan the samples still to make, run them on an engine, write each
result atomically as it arrives, then rebuild the dataset-level files (no bpy in this process).

Resume: a complete sample folder (its manifest verifies) is never made again, a damaged one is made
again; a sample folder of another dataset stops the run before anything is made (one line); a
failure record of kind "error" (the sample failed every attempt, deterministically) is kept; one of
kind "crash" (its worker died) is tried again. Shards: ``shard = (I, M)`` makes the indices ``i``
with ``i % M == I``. The run holds the output folder's lock (:func:`layout.claim_dataset`).
"""
from __future__ import annotations

import dataclasses
import pathlib
import sys
import time

from studio.generate import dataset_files, layout
from studio.generate.config import GenerateConfig, config_digest
from studio.generate.progress import Progress
from studio.generate.tasks import SampleResult, SampleTask

DEFAULT_MAX_SAMPLES_PER_WORKER = 25
# render-free (sensors.rgb: false): a worker imports Blender only for a blanket's cloth, so bpy's
# memory growth over long render loops does not apply; a restart (spawn, torch, Anny: ~3 s) is rarer
DEFAULT_MAX_SAMPLES_PER_WORKER_RENDER_FREE = 500


def default_max_samples_per_worker(cfg: GenerateConfig) -> int:
    """Samples a worker makes before it is replaced when ``--max-samples-per-worker`` is not given."""
    return DEFAULT_MAX_SAMPLES_PER_WORKER if cfg.sensors.rgb else DEFAULT_MAX_SAMPLES_PER_WORKER_RENDER_FREE


@dataclasses.dataclass(frozen=True)
class GenerateOptions:
    """A validated ``generate`` command. ``workers`` None: the engine's default (local: 1, ray
    with an address: the cluster's CPUs)."""

    out: pathlib.Path
    num: int
    config: GenerateConfig
    seed: int = 0
    workers: int | None = None
    engine: str = "local"
    address: str | None = None
    shard: tuple[int, int] = (0, 1)
    max_samples_per_worker: int | None = None  # None: default_max_samples_per_worker(config)
    merge_only: bool = False
    progress: bool = True

    def mine(self, index: int) -> bool:
        i, m = self.shard
        return index % m == i


@dataclasses.dataclass
class RunReport:
    """One run: what it made and how fast (``stats``: per-sample worker measurements)."""

    todo: int
    skipped: int
    made: int
    failed: int
    seconds: float
    engine_seconds: float
    stats: list[dict]
    summary: dataset_files.DatasetSummary

    @property
    def rate(self) -> float:
        """Samples (made or failed) per second of the engine's run (worker start-up included)."""
        return (self.made + self.failed) / self.engine_seconds if self.engine_seconds > 0 else 0.0

    @property
    def peak_rss_mb(self) -> float:
        return max((s.get("peak_rss_mb", 0.0) for s in self.stats), default=0.0)


def make_engine(opts: GenerateOptions):
    from studio.generate.engines import LocalEngine, RayEngine

    retries = opts.config.retries.crash_retries
    per_worker = opts.max_samples_per_worker or default_max_samples_per_worker(opts.config)
    if opts.engine == "ray":
        return RayEngine(opts.workers, per_worker, retries, opts.address)
    return LocalEngine(opts.workers or 1, per_worker, retries)


def plan(opts: GenerateOptions, scan: "layout.SampleScan | None" = None) -> tuple[list[int], int]:
    """The indices this run makes, and how many of its shard's indices are already finished
    (complete samples, whose manifests verify, and "error" failures)."""
    if scan is None:
        scan = layout.scan_samples(opts.out, config_digest(opts.config, opts.seed))
    done = scan.complete
    failed = layout.failures(opts.out)
    todo, skipped = [], 0
    for i in range(opts.num):
        if not opts.mine(i):
            continue
        if i in done or (i in failed and failed[i].get("kind") != "crash"):
            skipped += 1
        else:
            todo.append(i)
    return todo, skipped


def generate(opts: GenerateOptions, log=print, claim=None) -> RunReport:
    """Run ``opts`` (already validated). ``claim``: the output folder, claimed by the caller
    (:func:`layout.claim_dataset`); None: claimed (and released) here. A sample folder of another
    dataset raises SpecError before anything is made or rebuilt."""
    if claim is None:
        with layout.claim_dataset(opts.out, opts.config, opts.seed, opts.shard, opts.merge_only) as own:
            return generate(opts, log, own)
    t0 = time.perf_counter()
    out = pathlib.Path(opts.out)
    digest = config_digest(opts.config, opts.seed)
    stats: list[dict] = []
    made = failed = 0
    todo: list[int] = []
    skipped = 0
    engine_s = 0.0
    scan = layout.scan_samples(out, digest, below=None if not opts.merge_only else opts.num)
    if scan.foreign:
        raise layout.foreign_error(out, scan, opts.seed)
    verified = set(scan.complete)
    if not opts.merge_only:
        n_partial = layout.clean_partials(claim, opts.mine)
        todo, skipped = plan(opts, scan)
        shard = f" (shard {opts.shard[0]}/{opts.shard[1]})" if opts.shard[1] > 1 else ""
        damaged = [i for i in todo if i in scan.damaged]
        log(f"generate: {len(todo)} samples to make{shard}, {skipped} already finished"
            + (f", {n_partial} partial folders of a killed run removed" if n_partial else "")
            + (f", {len(damaged)} damaged samples made again (first: {damaged[0]}: {scan.damaged[damaged[0]]})"
               if damaged else ""))
        if todo:
            engine = make_engine(opts)
            threads = engine.threads_per_worker()
            tasks = [SampleTask(opts.config, opts.seed, i, threads) for i in todo]
            bar = Progress(len(tasks), enabled=opts.progress)

            def on_result(res: SampleResult) -> None:
                nonlocal made, failed
                if res.ok:
                    layout.write_sample(out, res.index, res.files, opts.seed, digest)
                    verified.add(res.index)
                    made += 1
                else:
                    layout.write_failure(out, res.index, res.failure)
                    failed += 1
                    print(f"generate: sample {res.index} failed: {res.failure['reason']}", file=sys.stderr)
                stats.append(dict(res.stats, ok=res.ok))
                bar.update(res.ok)

            t_engine = time.perf_counter()
            try:
                engine.run(tasks, on_result)
            finally:
                bar.close()
                engine_s = time.perf_counter() - t_engine
        scan = None  # other shards may have written meanwhile: what is not ours is verified again
    summary = dataset_files.rebuild(out, opts.config, opts.seed, opts.num, frozenset(verified), scan)
    report = RunReport(len(todo), skipped, made, failed, time.perf_counter() - t0, engine_s, stats, summary)
    return report
