"""Where samples run: ``local`` (a pool of worker processes) or ``ray`` (Ray tasks on a local or
remote cluster). Both run :func:`studio.generate.worker.make_sample` and hand each
:class:`SampleResult` to the driver, which alone writes to disk.

* **local**: ``concurrent.futures.ProcessPoolExecutor`` with the spawn start method (a fresh
  interpreter per worker: bpy is not fork-safe); each worker exits after
  ``max_samples_per_worker`` samples and is replaced (``max_tasks_per_child``), which bounds bpy's
  memory growth over long loops. A worker that dies (segfault, OOM kill) breaks the pool: the pool
  is restarted, the samples that were in flight are re-run one at a time (so the culprit is found
  and the others are not blamed), and a sample that kills its worker ``crash_retries + 1`` times is
  recorded as a failure of kind "crash".
* **ray**: the same function as a Ray task (``num_cpus=1``, ``max_calls`` = the worker bound,
  ``max_retries`` = ``crash_retries`` for dead workers); ``ray.init()`` starts a local cluster of
  ``workers`` CPUs, or ``--address`` joins a running one. Results travel through Ray's object
  store, so the cluster needs no shared file system; every node needs hmr-studio installed.
"""
from __future__ import annotations

import collections
import concurrent.futures as cf
import multiprocessing
import os
import sys
from typing import Callable, Iterable

from studio.generate.tasks import SampleResult, SampleTask

OnResult = Callable[[SampleResult], None]


def _crash_failure(task: SampleTask, tries: int, detail: str) -> SampleResult:
    reason = f"the worker process died while making this sample ({tries} tries): {detail}"
    return SampleResult(task.index, False, failure={"index": task.index, "seed": task.seed, "kind": "crash",
                                                    "reason": reason, "attempts": []})


def _error_failure(task: SampleTask, e: BaseException) -> SampleResult:
    reason = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
    return SampleResult(task.index, False, failure={"index": task.index, "seed": task.seed, "kind": "error",
                                                    "reason": reason, "attempts": []})


class LocalEngine:
    """A pool of ``workers`` Blender processes on this machine."""

    name = "local"

    def __init__(self, workers: int, max_samples_per_worker: int, crash_retries: int, quiet: bool = True, log=None):
        self.log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self.workers = workers
        self.max_samples_per_worker = max_samples_per_worker
        self.crash_retries = crash_retries
        self.quiet = quiet

    def threads_per_worker(self) -> int:
        return max(1, (os.cpu_count() or 1) // self.workers)

    def run(self, tasks: Iterable[SampleTask], on_result: OnResult) -> None:
        from studio.generate.worker import init_worker, make_sample

        ctx = multiprocessing.get_context("spawn")
        queue = collections.deque(tasks)
        crashes: collections.Counter = collections.Counter()
        suspects: set[int] = set()
        while queue:
            pool = cf.ProcessPoolExecutor(self.workers, mp_context=ctx, initializer=init_worker,
                                          initargs=(self.quiet, True), max_tasks_per_child=self.max_samples_per_worker)
            inflight: dict[cf.Future, SampleTask] = {}
            lost: list[SampleTask] = []
            try:
                def can_submit() -> bool:
                    # a suspect of an earlier crash runs alone; otherwise keep every worker busy
                    if not queue or any(t.index in suspects for t in inflight.values()):
                        return False
                    if queue[0].index in suspects:
                        return not inflight
                    return len(inflight) < 2 * self.workers

                while (queue or inflight) and not lost:
                    while can_submit():
                        t = queue.popleft()
                        inflight[pool.submit(make_sample, t)] = t
                    done, _ = cf.wait(inflight, return_when=cf.FIRST_COMPLETED)
                    for f in done:
                        self._collect(inflight.pop(f), f, on_result, suspects, lost)
            except KeyboardInterrupt:
                # Ctrl-C: the workers ignore SIGINT; stop them now instead of letting the shutdown wait
                # for every sample already handed out (the driver writes samples: nothing is half-made)
                terminate_pool_processes(pool)
                raise
            finally:
                pool.shutdown(wait=True, cancel_futures=True)
            for f, t in inflight.items():  # the pool broke: what was still in it
                if f.cancelled():
                    queue.appendleft(t)
                else:
                    self._collect(t, f, on_result, suspects, lost)
            if lost:
                self.log(f"generate: a worker process died; pool restarted, samples "
                         f"{', '.join(str(t.index) for t in sorted(lost, key=lambda t: t.index))} re-run one at a time")
            for t in sorted(lost, key=lambda t: t.index, reverse=True):
                crashes[t.index] += 1
                if crashes[t.index] > self.crash_retries:
                    on_result(_crash_failure(t, crashes[t.index], "the pool lost its worker (killed or crashed)"))
                else:
                    suspects.add(t.index)
                    queue.appendleft(t)

    @staticmethod
    def _collect(t: SampleTask, f: cf.Future, on_result: OnResult, suspects: set, lost: list) -> None:
        try:
            res = f.result()
        except cf.process.BrokenProcessPool:
            lost.append(t)
            return
        except Exception as e:  # noqa: BLE001 - e.g. a result that cannot be pickled
            res = _error_failure(t, e)
        suspects.discard(t.index)
        on_result(res)


_RAY_READY = {"init": False}


def _ray_sample(task: SampleTask) -> SampleResult:
    """The Ray task: one sample in a Ray worker process (set up once per process)."""
    from studio.generate.worker import init_worker, make_sample

    if not _RAY_READY["init"]:
        init_worker(quiet=True, watch_parent=False)
        _RAY_READY["init"] = True
    return make_sample(task)


class RayEngine:
    """Ray tasks: a local cluster of ``workers`` CPUs, or the cluster at ``address``."""

    name = "ray"

    def __init__(self, workers: int | None, max_samples_per_worker: int, crash_retries: int, address: str | None = None):
        self.workers = workers
        self.max_samples_per_worker = max_samples_per_worker
        self.crash_retries = crash_retries
        self.address = address

    def threads_per_worker(self) -> int:
        return 1  # one CPU per task

    def run(self, tasks: Iterable[SampleTask], on_result: OnResult) -> None:
        import ray

        kwargs = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
        started = not ray.is_initialized()
        if started:
            if self.address:
                ray.init(address=self.address, **kwargs)
            else:
                ray.init(num_cpus=self.workers, object_store_memory=512 * 2**20, **kwargs)
        try:
            remote = ray.remote(num_cpus=1, max_calls=self.max_samples_per_worker, max_retries=self.crash_retries,
                                retry_exceptions=False)(_ray_sample)
            concurrency = self.workers or max(1, int(ray.cluster_resources().get("CPU", 1)))
            queue = collections.deque(tasks)
            inflight: dict = {}
            while queue or inflight:
                while queue and len(inflight) < 2 * concurrency:
                    t = queue.popleft()
                    inflight[remote.remote(t)] = t
                ready, _ = ray.wait(list(inflight), num_returns=1)
                for ref in ready:
                    t = inflight.pop(ref)
                    try:
                        res = ray.get(ref)
                    except ray.exceptions.RayTaskError as e:  # make_sample raised (it catches a sample's own errors)
                        res = _error_failure(t, e)
                    except ray.exceptions.RayError as e:  # the worker died on every retry, or the node was lost
                        res = _crash_failure(t, self.crash_retries + 1, f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}")
                    on_result(res)
        finally:
            if started:
                ray.shutdown()


def terminate_pool_processes(pool) -> None:
    """SIGTERM every live worker process of a ``concurrent.futures.ProcessPoolExecutor`` (its
    ``_processes``, a private attribute stable since Python 3.2; nothing if it is absent)."""
    for proc in list((getattr(pool, "_processes", None) or {}).values()):
        try:
            if proc.is_alive():
                proc.terminate()
        except (OSError, ValueError, AttributeError):  # pragma: no cover - already gone
            pass
