"""The torch side on a GPU: the check a user runs first on a CUDA machine (issue 14 item 5).

Runs the same work on the CPU and on ``--device`` and prints, per part, the time on each and how far
the results lie apart:

1. the body model (Anny), forward + backward of B = 64 bodies;
2. the camera estimator (``fit``) on the standing preset's two ray-cast views (front 0.7 m, side
   1.5 m) and on the front view alone: fit time, the mode's joint error to the ground truth on each
   device, and the distance between the two modes;
3. the default learned estimator (the registry's default) on the front view;
4. sensor fusion (``fuse``) of a hand-made distribution (benchmarks/fusion.py's) with K = 10 points,
   and the learned estimator's flow distribution with the same points (the latent path);
5. with ``--episode``: one closed-loop episode of the standing preset (ray casts, no Cycles), its
   final all-joint error and wall time on each device;
6. training (``train-estimator --torch-device``): ``--train-steps`` steps of the default flow on the
   same batches, the time per step and the held-out NLL per dimension after them.

The estimator and fusion take CPU inputs and return CPU results and compute on their body model's
device (``BodyModel.on(device)``; pipeline/body/device.py). Float rounding differs between devices
and L-BFGS amplifies it, so the fits may land a little apart: the check fails (exit code 1) where the
body model differs by more than 0.1 mm or a mode's joints by more than ``--tolerance-mm`` (default
10) on average, and where any part raises. On a machine without a GPU, ``--device cpu`` runs the
same comparison CPU against CPU with the device harness on (``device_discipline``: a tensor made
without naming its device fails), which is what the tests check here.

    .venv/bin/python benchmarks/gpu_check.py [--device cuda|cuda:N|cpu] [--episode] [--train-steps 5] [--tolerance-mm 10]
"""
from __future__ import annotations

import argparse
import contextlib
import sys
import time

import numpy as np
import torch

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parent))  # benchmarks/fusion.py


def _sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def _timed(fn, dev: torch.device, context=contextlib.nullcontext):
    with context():
        _sync(dev)
        t = time.perf_counter()
        out = fn()
        _sync(dev)
    return out, time.perf_counter() - t


def _joints(model, params) -> np.ndarray:
    with torch.no_grad():
        return model(params.to(model.dtype)).joints[0].double().cpu().numpy()


def _mm(a: np.ndarray, b: np.ndarray) -> float:
    return 1000.0 * float(np.linalg.norm(a - b, axis=-1).mean())


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda", help="the device to check against the CPU (cuda, cuda:N; cpu: a self-check)")
    ap.add_argument("--episode", action="store_true", help="also one closed-loop episode on each device")
    ap.add_argument("--train-steps", type=int, default=5, help="training steps of the default flow on each device")
    ap.add_argument("--tolerance-mm", type=float, default=10.0, help="largest mean distance of the two devices' modes [mm]")
    args = ap.parse_args(argv)

    from pipeline.body.device import DeviceError, device_discipline, torch_device
    from pipeline.body.model import BodyModel, BodyParams

    try:
        dev = torch_device(args.device)
    except DeviceError as e:
        print(f"gpu_check: error: --device: {e}", file=sys.stderr)
        return 2
    cpu = torch.device("cpu")
    # CPU against CPU: the second run inside the device harness, so the check still means something
    harness = device_discipline if dev.type == "cpu" else contextlib.nullcontext
    label = f"{dev} (harness)" if dev.type == "cpu" else str(dev)
    print(f"torch {torch.__version__}; {label}"
          + (f": {torch.cuda.get_device_name(dev)}" if dev.type == "cuda" else ""))
    failures: list[str] = []
    rows: list[tuple[str, str, str, str]] = []

    def row(part: str, t_cpu: float, t_dev: float, diff: str) -> None:
        rows.append((part, f"{1000 * t_cpu:9.1f}", f"{1000 * t_dev:9.1f}", diff))

    model = BodyModel()
    model_dev = model.on(dev)

    # 1. the body model
    g = torch.Generator().manual_seed(0)
    B = 64
    params = BodyParams(0.3 * torch.randn(B, 19, 3, generator=g), 0.5 * torch.randn(B, 3, generator=g),
                        torch.randn(B, 3, generator=g), torch.rand(B, 6, generator=g))

    def body(m):
        p = BodyParams(*(t.clone().requires_grad_(True) for t in params.tensors()))
        v = m(p).vertices
        v.square().sum().backward()
        return v.detach().cpu(), p.pose.grad.detach().cpu()

    body(model_dev)  # warm (kernels, caches)
    (v0, g0), t0 = _timed(lambda: body(model), cpu)
    (v1, g1), t1 = _timed(lambda: body(model_dev), dev, harness)
    dv = 1000.0 * float((v0 - v1).abs().max())
    row("body model B=64 fwd+bwd", t0, t1, f"max |dv| {dv:.4f} mm")
    if dv > 0.1:
        failures.append(f"body model: vertices differ by {dv:.4f} mm")

    # 2, 3. the estimators
    from pipeline.estimation.conformance import standing_views
    from pipeline.estimation.estimator import CameraEstimator
    from pipeline.loop.episode import make_estimator
    from pipeline.loop.registry import DEFAULT_ESTIMATOR

    evs, gt = standing_views(model)
    fits = {}
    for name, make, ev in (("fit, two views", lambda m: CameraEstimator(m), evs),
                           ("fit, front view", lambda m: CameraEstimator(m), evs[0]),
                           (f"{DEFAULT_ESTIMATOR}, front view", lambda m: make_estimator(DEFAULT_ESTIMATOR, m, "floor"), evs[0])):
        try:
            e0, e1 = make(model), make(model_dev)
            d0, t0 = _timed(lambda: e0.fit(ev, support_hint="floor", num_samples=64, seed=0), cpu)
            d1, t1 = _timed(lambda: e1.fit(ev, support_hint="floor", num_samples=64, seed=0), dev, harness)
        except Exception as e:  # noqa: BLE001 - report every part
            failures.append(f"{name}: {type(e).__name__}: {e}")
            continue
        j0, j1 = _joints(model, d0.ml), _joints(model, d1.ml)
        apart = _mm(j0, j1)
        row(name, t0, t1, f"error {_mm(j0, gt):.1f} / {_mm(j1, gt):.1f} mm, modes {apart:.2f} mm apart")
        fits[name] = (d0, d1)
        if apart > args.tolerance_mm:
            failures.append(f"{name}: the modes lie {apart:.1f} mm apart (> {args.tolerance_mm:g})")
        if d1.samples.pose.device.type != "cpu":
            failures.append(f"{name}: returned samples on {d1.samples.pose.device}, not the CPU")

    # 4. fusion
    from fusion import distribution, true_params
    from pipeline.estimation.fusion import fuse, posterior_after
    from pipeline.estimation.uncertainty import forward_samples
    from pipeline.sensing.measurements import SurfacePoints

    truth = forward_samples(model, true_params())
    rng = np.random.default_rng(0)
    idx = rng.choice(truth.vertices.shape[1], size=10, replace=False)
    pts = SurfacePoints(truth.vertices[0, idx].double().numpy(), np.full(10, "touch"), np.full(10, 0.01))
    # the standing preset's ground-truth surface: the points fused into the estimators' distributions
    import dataclasses

    from pipeline.scene.resolve import resolve_scene
    from pipeline.scene.spec import load_scene

    spec = load_scene("standing")
    hv = np.asarray(resolve_scene(dataclasses.replace(spec, robot=dataclasses.replace(spec.robot, enabled=False)),
                                  model).human_vertices)
    scene_pts = SurfacePoints(hv[np.random.default_rng(1).choice(len(hv), size=10, replace=False)],
                              np.full(10, "touch"), np.full(10, 0.01))
    cases = [("fuse, hand-made Gaussian", distribution(64, 0, 0.1), _joints(model, true_params()), pts)]
    learned = fits.get(f"{DEFAULT_ESTIMATOR}, front view")
    if learned is not None:
        cases.append((f"fuse, {DEFAULT_ESTIMATOR}'s distribution", learned[0], gt, scene_pts))
    try:  # the flow's own distribution (no refinement): fusion in its latent space
        from pipeline.estimation.learned import LearnedEstimator

        flow_dist = LearnedEstimator(model, refine_views=None).fit(evs[0], num_samples=64, seed=0)
        cases.append(("fuse, the flow's distribution (latent)", flow_dist, gt, scene_pts))
    except Exception as e:  # noqa: BLE001
        failures.append(f"the flow's distribution: {type(e).__name__}: {e}")
    for name, dist, ref, pts in cases:
        try:
            r0, t0 = _timed(lambda: posterior_after(dist, fuse(model, dist, pts)), cpu)
            r1, t1 = _timed(lambda: posterior_after(dist, fuse(model_dev, dist, pts)), dev, harness)
        except Exception as e:  # noqa: BLE001
            failures.append(f"{name}: {type(e).__name__}: {e}")
            continue
        j0, j1 = _joints(model, r0.ml), _joints(model, r1.ml)
        apart = _mm(j0, j1)
        row(name, t0, t1, f"error {_mm(j0, ref):.1f} / {_mm(j1, ref):.1f} mm, modes {apart:.2f} mm apart")
        if apart > args.tolerance_mm:
            failures.append(f"{name}: the modes lie {apart:.1f} mm apart (> {args.tolerance_mm:g})")

    # 6 (printed before the episode). training: a few steps of the default flow on the same batches
    try:
        import tempfile

        from pipeline.estimation.training import Trainer, TrainingConfig, smoke_metrics
        from pipeline.estimation.training_data import TrainingDataGenerator

        sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))
        from studio.train_estimator import default_data_config

        gen = TrainingDataGenerator(default_data_config())
        steps = args.train_steps
        batches = [gen.generate(1000 + k) for k in range(steps)] + [gen.generate(99)]
        cfg = TrainingConfig(steps=steps, checkpoint_every=10 ** 6)
        held, times = [], []
        threads = torch.get_num_threads()  # Trainer.run sets one thread: restored after
        for d, ctx in ((cpu, contextlib.nullcontext), (dev, harness)):
            with tempfile.TemporaryDirectory() as tmp:
                tr = Trainer(tmp, cfg, lambda k: batches[k], model=model, log=lambda m: None, device=d)
                _, t = _timed(lambda: tr.run(), d, ctx)
                held.append(smoke_metrics(tr.flow.eval(), tr.codec, batches[-1])["nll_per_dim"])
                times.append(t / steps)
        torch.set_num_threads(threads)
        row(f"training step (default flow, {steps} steps)", times[0], times[1],
            f"held-out NLL/dim {held[0]:.4f} / {held[1]:.4f}")
        if abs(held[0] - held[1]) > 0.05:
            failures.append(f"training: held-out NLL/dim {held[0]:.4f} vs {held[1]:.4f}")
    except Exception as e:  # noqa: BLE001
        failures.append(f"training: {type(e).__name__}: {e}")

    # 5. one episode
    if args.episode:
        from pipeline.loop.episode import EpisodeOptions, episode_spec, set_up_episode
        from pipeline.scene.resolve import resolve_scene
        from pipeline.scene.sim_world import SimWorld
        from pipeline.scene.spec import load_scene

        from pipeline.scene.robot_views import attach_robot

        res = resolve_scene(episode_spec(load_scene("standing"), 0, 1.0), model)
        attach_robot(res, "standing")  # the robot's states per view (no blanket in this preset)
        finals = []
        # (no harness here: the rest of the loop is CPU code outside the device contract)
        for d, ctx in ((cpu, contextlib.nullcontext), (dev, contextlib.nullcontext)):
            setup = set_up_episode(res, model, EpisodeOptions(torch_device=str(d)))
            ep, t = _timed(lambda: setup.run(SimWorld(res, model)), d, ctx)
            finals.append((np.asarray(ep.stages[-1].joints, dtype=np.float64), t))
        apart = _mm(finals[0][0], finals[1][0])
        gtj = res.body.joints[0].double().numpy()
        row("episode (standing, ray casts)", finals[0][1], finals[1][1],
            f"final {_mm(finals[0][0], gtj):.1f} / {_mm(finals[1][0], gtj):.1f} mm, {apart:.2f} mm apart")

    print(f"\n{'part':42s} {'cpu ms':>9s} {'device ms':>9s}  difference (cpu / {label})")
    for r in rows:
        print(f"{r[0]:42s} {r[1]} {r[2]}  {r[3]}")
    if failures:
        print("\nFAILED:\n  " + "\n  ".join(failures))
        return 1
    print("\nok: every part ran on both and agrees within the tolerances")
    return 0


if __name__ == "__main__":
    sys.exit(main())
