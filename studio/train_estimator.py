"""``hmr-studio train-estimator``: train the learned estimator's flow on the studio's own data.

    DIR/config.json          the training and data settings (a rerun with others is refused)
    DIR/checkpoint.pt        weights, optimiser, step, log (atomic; a rerun resumes from it)
    DIR/training_log.jsonl   one line per step (losses, learning rate, seconds)
    DIR/weights.pt           the trained flow (float16) when the last step is done
    DIR/curves.png           the loss curves
    DIR/heldout.json         held-out numbers on batches the training never drew

Reproducible (same seed and steps: the same weights) and resumable (``--hours`` stops at a
checkpoint; the same command continues). No Blender: the data come from
``pipeline.estimation.training_data`` (ray casts of the real Anny mesh, a detector model).
"""
from __future__ import annotations

import hashlib
import json
import pathlib
import sys

HELDOUT_SEED = 10**9  # batches from here on are never drawn by training (steps < 10^9)


def add_parser(sub) -> None:
    p = sub.add_parser("train-estimator", help="train the learned estimator (a conditional flow) on generated data")
    p.add_argument("--out", required=True, help="output folder (weights, config, log, curves; reruns resume)")
    p.add_argument("--hours", type=float, default=None, help="stop after this much time (resume later)")
    p.add_argument("--steps", type=int, default=20000, help="optimiser steps in all")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--detector-model", choices=("simulated", "blazepose"), default="simulated",
                   help="the detector model the training data go through: the simulated detector's, or the "
                        "BlazePose-like model fitted to BlazePose on the studio's renders "
                        "(blend_assets/detector_models/blazepose/model.json, `hmr-studio fit-detector-model`)")
    p.add_argument("--mask-grid", default="16x12",
                   help="COLSxROWS of the coarse person mask the flow sees, or 'none' (keypoints and camera only; "
                        "the first committed model)")
    p.add_argument("--data-workers", type=int, default=1,
                   help="processes drawing the next batches while a step trains (0: draw in the training process); "
                        "the weights do not depend on it")
    p.add_argument("--keypoint-samples", type=int, default=0,
                   help="flow draws per body that get the 2D/3D keypoint losses besides the mode (the first "
                        "committed model: 2)")
    p.add_argument("--torch-device", default="cpu", metavar="cpu|cuda[:N]|auto",
                   help="where the flow trains: cpu (the default; the committed weights), cuda (a CUDA GPU; "
                        "refused where torch sees none) or auto; the data are drawn on the CPU. A run may resume "
                        "on another device (checkpoints hold CPU tensors); the same seed gives the same weights "
                        "on the CPU (on a GPU, within rounding)")
    p.set_defaults(func=cmd_train_estimator)


def _fail(msg: str) -> int:
    print(f"hmr-studio: error: {msg}", file=sys.stderr)
    return 2


def cmd_train_estimator(args) -> int:
    from pipeline import files
    from pipeline.estimation.training import Trainer, TrainingConfig
    from pipeline.estimation.training_data import TrainingDataGenerator

    if args.steps < 1:
        return _fail(f"--steps: must be >= 1 (got {args.steps})")
    if args.seed < 0:
        return _fail(f"--seed: must be >= 0 (got {args.seed})")
    if args.hours is not None and not args.hours > 0:
        return _fail(f"--hours: must be > 0 (got {args.hours})")
    if args.keypoint_samples < 0:
        return _fail(f"--keypoint-samples: must be >= 0 (got {args.keypoint_samples})")
    if args.data_workers < 0:  # every check before the folder is claimed: a refusal writes nothing
        return _fail(f"--data-workers: must be >= 0 (got {args.data_workers})")
    try:
        grid = parse_mask_grid(args.mask_grid)
    except ValueError as e:
        return _fail(str(e))
    from pipeline.body.device import DeviceError, torch_device

    try:
        device = torch_device(getattr(args, "torch_device", "cpu"))
    except DeviceError as e:
        return _fail(f"--torch-device: {e}")
    from pipeline.estimation.flow import FlowConfig

    cfg = TrainingConfig(seed=args.seed, steps=args.steps, keypoint_samples=args.keypoint_samples,
                         flow=FlowConfig(mask_grid=grid))
    data_cfg = default_data_config(grid)
    if args.detector_model == "blazepose":
        from pipeline.estimation.detector_models import blazepose_training_data

        try:
            data_cfg = blazepose_training_data(data_cfg)
        except (FileNotFoundError, ValueError) as e:
            return _fail(f"--detector-model blazepose: {e}")
    settings = {"training": cfg.to_dict(), "data": repr(data_cfg), "detector_model": args.detector_model}
    text = json.dumps(settings, indent=1, sort_keys=True)
    try:  # the marker first (a folder holding another training is refused), the lock for the run
        claim = files.claim_output_dir(args.out, "train-estimator", hashlib.sha256(text.encode()).hexdigest())
    except files.OutputDirError as e:
        return _fail(str(e))
    out = claim.path
    files.atomic_write_text(out / "config.json", text)
    gen = TrainingDataGenerator(data_cfg)
    with claim:
        draw = (lambda k: gen.generate(_seed(args.seed, k))) if args.data_workers == 0 else \
            PrefetchedBatches(data_cfg, args.seed, args.data_workers)
        try:
            trainer = Trainer(out, cfg, draw, device=device)
            res = trainer.run(None if args.hours is None else 3600.0 * args.hours)
        finally:
            if isinstance(draw, PrefetchedBatches):
                draw.close()
        _write_curves(out, trainer.history)
        if res["done"]:
            from pipeline.estimation.training import smoke_metrics

            held = [smoke_metrics(trainer.flow.eval(), trainer.codec, gen.generate(_seed(args.seed, HELDOUT_SEED + i)))
                    for i in range(4)]
            files.atomic_write_text(out / "heldout.json", json.dumps(held, indent=1))
    if res["done"]:
        print(f"trained {res['step']} steps; held-out NLL/dim {sum(h['nll_per_dim'] for h in held) / len(held):.3f}; "
              f"wrote {out / 'weights.pt'}")
    else:
        print(f"stopped at step {res['step']}/{cfg.steps} (checkpointed); run the same command to continue")
    return 0


def parse_mask_grid(text: str) -> tuple[int, int] | None:
    """'16x12' -> (16, 12); 'none' -> None; anything else: one ValueError naming the value."""
    if str(text).lower() == "none":
        return None
    parts = str(text).lower().split("x")
    try:
        cols, rows = (int(v) for v in parts)
    except ValueError:
        raise ValueError(f"--mask-grid: expected COLSxROWS (e.g. 16x12) or 'none', got {text!r}") from None
    if cols < 1 or rows < 1 or cols * rows > 4096:
        raise ValueError(f"--mask-grid: cols and rows must be >= 1 and cols*rows <= 4096, got {text!r}")
    return cols, rows


def default_data_config(mask_grid: tuple[int, int] | None = (16, 12)):
    """The training data: every pose source but the held-out test poses
    (``blend_assets/pose_split.yaml``), a quarter of the upper-body joints redrawn within their
    limits (the training library is small: 7 poses), the suites' views and occluders, the coarse
    person mask on ``mask_grid`` (None: none)."""
    from pipeline.body.pose_library import held_out_poses
    from pipeline.estimation.training_data import PoseSource, TrainingDataConfig

    return TrainingDataConfig(poses=PoseSource(exclude=held_out_poses(), uniform_probability=0.25), mask_grid=mask_grid)


_WORKER_GEN = None
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def _worker_init(data_cfg) -> None:
    global _WORKER_GEN
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the driver's to handle (it stops the pool)
    from studio.generate.worker import start_parent_watch

    start_parent_watch()  # exit when the driver dies (no orphans waiting for batches forever)
    import torch

    from pipeline.estimation.training_data import TrainingDataGenerator

    torch.set_num_threads(1)
    _WORKER_GEN = TrainingDataGenerator(data_cfg)


def _worker_generate(seed: int):
    return _WORKER_GEN.generate(seed)


class PrefetchedBatches:
    """``draw(step)`` as the trainer calls it, with the next ``workers`` batches drawn ahead in
    other processes. A batch is a pure function of its seed, so the weights do not depend on this."""

    def __init__(self, data_cfg, seed: int, workers: int = 1):
        import concurrent.futures
        import multiprocessing

        import os

        self.seed = int(seed)
        self.workers = int(workers)
        # one thread per worker: numpy's BLAS reads these when a spawned process loads it (this
        # process's libraries are loaded already); restored by close()
        self._saved_env = {k: os.environ.get(k) for k in _THREAD_VARS}
        os.environ.update({k: "1" for k in _THREAD_VARS})
        self.pool = concurrent.futures.ProcessPoolExecutor(
            self.workers, mp_context=multiprocessing.get_context("spawn"), initializer=_worker_init, initargs=(data_cfg,))
        self.pending: dict = {}

    def _submit(self, step: int) -> None:
        if step not in self.pending:
            self.pending[step] = self.pool.submit(_worker_generate, _seed(self.seed, step))

    def __call__(self, step: int):
        for k in [s for s in self.pending if s < step]:  # a resumed or skipped step's stale futures
            self.pending.pop(k).cancel()
        self._submit(step)
        for k in range(step + 1, step + 1 + self.workers):
            self._submit(k)
        return self.pending.pop(step).result()

    def close(self) -> None:
        import os

        from studio.generate.engines import terminate_pool_processes

        terminate_pool_processes(self.pool)  # batches in flight are not needed: they are pure functions of their seed
        self.pool.shutdown(wait=False, cancel_futures=True)
        for k, v in self._saved_env.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _seed(seed: int, step: int) -> int:
    """The data seed of batch ``step`` of a training with ``seed`` (disjoint across seeds)."""
    return seed * (10**9 + 7) + step


def _write_curves(out: pathlib.Path, history: list[dict]) -> None:
    if not history:
        return
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pipeline.evaluation.report import atomic_savefig

    steps = np.array([h["step"] for h in history])
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.2))
    for ax, key, label in zip(axes, ("nll_per_dim", "kp2d", "kp3d_m"),
                              ("NLL per dimension", "2D keypoint error (normalised)", "3D joint error [m]")):
        vals = np.array([h.get(key, np.nan) for h in history], dtype=float)
        k = max(1, len(vals) // 200)
        smooth = np.convolve(vals, np.ones(k) / k, mode="valid") if len(vals) >= k else vals
        ax.plot(steps[: len(smooth)] + k // 2, smooth)
        finite = vals[np.isfinite(vals)]
        if len(finite) > 10:  # an outlier batch must not flatten the curve
            lo, hi = np.percentile(finite, [1, 99])
            ax.set_ylim(lo - 0.05 * (hi - lo), hi + 0.05 * (hi - lo))
        ax.set_title(label)
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    atomic_savefig(fig, out / "curves.png")

