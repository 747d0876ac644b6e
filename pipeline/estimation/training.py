"""Training the learned estimator's conditional flow, reproducibly and resumably.

Loss (ProHMR's, on what a robot has): the negative log-likelihood of the true targets, plus, on
the flow's mode (z = 0) and on ``keypoint_samples`` draws per body, the 2D reprojection error of
the true COCO keypoints (normalised camera coordinates, in-frame keypoints only) and the 3D error
of the root-relative joints, through the real Anny body model.

Reproducible: batch ``k`` is drawn from ``[seed, k]`` (the data generator is a pure function of
its seed), the weights are initialised from ``seed``, one torch thread; the same seed and steps
give the same weights. Resumable: a checkpoint (weights, optimiser, step, log) is written
atomically every ``checkpoint_every`` steps; a rerun continues from it and ends at the same
weights as an uninterrupted run.

Devices: ``Trainer(..., device=...)`` trains on a CUDA GPU: the weights are initialised on the CPU
from ``seed`` and then moved (the same start on every device), the batches are drawn on the CPU and
moved, the keypoint losses' Anny runs there too (``BodyModel.on``); checkpoints and weights are
written as CPU tensors, so a run resumes on another device and its weights load anywhere. The same
seed gives the same weights on the CPU; on CUDA the backward passes' atomic adds (Anny's warp skinning,
indexing) make two runs differ in the last bits (docs/conventions.md "Devices").
"""
from __future__ import annotations

import dataclasses
import io
import json
import math
import pathlib
import time
from typing import Callable

import numpy as np
import torch

from pipeline.body.model import BodyModel, BodyParams
from pipeline.estimation.flow import ConditionalFlow, FlowConfig, TargetCodec, Targets, features
from pipeline.files import atomic_write_bytes, atomic_write_text
from pipeline.rotations import matrix_to_axis_angle_stable

CHECKPOINT = "checkpoint.pt"
WEIGHTS = "weights.pt"
LOG = "training_log.jsonl"


@dataclasses.dataclass(frozen=True)
class TrainingConfig:
    """seed: weights and data; steps: optimiser steps; lr: peak learning rate (cosine decay to
    ``lr_final``, ``warmup`` steps of linear warm-up); keypoint_bodies: how many of a batch's
    bodies get the keypoint losses (each costs an Anny forward); keypoint_samples: flow draws per
    such body that get them too (default 0: the mode only, as ProHMR's released configuration, whose
    losses on the samples weigh 0; with 2 draws at weight 10 the first model's samples collapsed onto
    the truth, ~50x too narrow: docs/estimator.md); weights of the 2D and 3D keypoint losses;
    checkpoint_every: steps; flow: the architecture (default: with a 16 x 12 coarse person mask)."""

    seed: int = 0
    steps: int = 20000
    lr: float = 5e-4
    lr_final: float = 2e-5
    warmup: int = 200
    weight_decay: float = 1e-5
    grad_clip: float = 5.0
    keypoint_bodies: int = 32
    keypoint_samples: int = 0
    weight_2d: float = 10.0
    weight_3d: float = 10.0
    checkpoint_every: int = 200
    flow: FlowConfig = FlowConfig(mask_grid=(16, 12))

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def batch_tensors(batch, codec: TargetCodec, mask: bool = False) -> dict[str, torch.Tensor]:
    """A ``TrainingBatch`` as the tensors training needs: features (N, 71), or (N, 71 + C) with
    ``mask`` (the batch's coarse person mask, C cells), targets y (N, 72), the true keypoints
    (N, 17, 2), in-frame (N, 17), joints in the camera frame (N, 17, 3)."""
    t = torch.from_numpy
    if mask and batch.mask is None:
        raise ValueError("batch_tensors: the flow sees a person mask but the batch has none "
                         "(TrainingDataConfig.mask_grid is None)")
    feats = features(t(batch.keypoints), t(batch.detected), t(batch.confidence), t(batch.camera_height),
                     t(batch.camera_pitch), t(batch.camera_roll), t(batch.mask) if mask else None)
    targets = Targets(t(batch.pose).float(), t(batch.orient_cam_matrix).float(), t(batch.phenotype).float(),
                      t(batch.root_cam).float())
    return {"features": feats, "y": codec.encode(targets), "kp_true": t(batch.keypoints_true).float(),
            "in_frame": t(batch.in_frame), "joints_cam": t(batch.joints3d_cam).float()}


def camera_frame_params(targets: Targets) -> BodyParams:
    """BodyParams that place the bodies in the CAMERA frame (global orientation = camera_from_body)."""
    return BodyParams(targets.pose.float(), matrix_to_axis_angle_stable(targets.rotation.float()),
                      targets.root_cam.float(), targets.phenotype.float())


# the keypoint losses' depth range: a wild early sample must not overflow Anny's forward [m]
LOSS_DEPTH_RANGE_M = (0.1, 10.0)


def keypoint_losses(model: BodyModel, codec: TargetCodec, y: torch.Tensor, kp_true: torch.Tensor,
                    in_frame: torch.Tensor, joints_cam: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(2D loss, 3D loss) of targets y (B, 72) against the truth: mean |projection - kp_true| over
    in-frame keypoints (normalised coordinates), mean |root-relative joint error| [m]. The bodies
    are posed in their own frame and moved by (R, t) here: no axis-angle on the way."""
    t = codec.decode(y)
    B = y.shape[0]
    zero = torch.zeros(B, 3, device=y.device)
    local = BodyParams(t.pose.float(), zero, zero, t.phenotype.float())
    out = model(local)
    R = t.rotation.float()
    z = t.root_cam[:, 2:3].clamp(*LOSS_DEPTH_RANGE_M)
    root = torch.cat([t.root_cam[:, :2] / t.root_cam[:, 2:3] * z, z], -1)
    kp = out.keypoints @ R.transpose(1, 2) + root[:, None]
    joints = out.joints @ R.transpose(1, 2)
    proj = kp[..., :2] / kp[..., 2:3].clamp_min(0.05)
    w = in_frame.float()
    l2d = ((proj - kp_true).norm(dim=-1) * w).sum() / w.sum().clamp_min(1.0)
    rel = joints - joints[:, :1]
    rel_true = joints_cam - joints_cam[:, :1]
    l3d = (rel - rel_true).norm(dim=-1).mean()
    return l2d, l3d


def _lr(cfg: TrainingConfig, step: int) -> float:
    if step < cfg.warmup:
        return cfg.lr * (step + 1) / cfg.warmup
    p = min(1.0, (step - cfg.warmup) / max(1, cfg.steps - cfg.warmup))
    return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1 + math.cos(math.pi * p))


def _cpu(obj):
    """``obj`` (a state dict, nested dicts and lists) with its tensors on the CPU (the same tensors
    where they are there already)."""
    if isinstance(obj, torch.Tensor):
        return obj.cpu()
    if isinstance(obj, dict):
        return {k: _cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_cpu(v) for v in obj)
    return obj


def _state_bytes(obj) -> bytes:
    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


class Trainer:
    """``Trainer(out, config, draw).run(max_seconds)``: ``draw(step)`` returns batch ``step``
    (a ``TrainingBatch``); everything is written under ``out`` (see the module docstring)."""

    def __init__(self, out: str | pathlib.Path, config: TrainingConfig, draw: Callable[[int], object],
                 model: BodyModel | None = None, log: Callable[[str], None] = print,
                 device: str | torch.device | None = None):
        self.out = pathlib.Path(out)
        self.config = config
        self.draw = draw
        self.device = torch.device("cpu") if device is None else torch.device(device)
        self.model = (model or BodyModel()).on(self.device)
        self.log = log
        self.codec = TargetCodec()
        torch.manual_seed(config.seed)
        with torch.device("cpu"):  # initialised on the CPU (the same start on every device), then moved
            self.flow = ConditionalFlow(config.flow)
        self.flow.to(self.device)
        self.opt = torch.optim.AdamW(self.flow.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.step = 0
        self.history: list[dict] = []
        self._resume()

    def _resume(self) -> None:
        path = self.out / CHECKPOINT
        if not path.exists():
            return
        state = torch.load(path, map_location="cpu", weights_only=False)
        if state["config"] != self.config.to_dict():
            raise ValueError(f"{path}: a checkpoint of other settings; use another --out")
        self.flow.load_state_dict(state["flow"])
        self.opt.load_state_dict(state["optimizer"])
        self.step = int(state["step"])
        self.history = list(state["history"])
        self.log(f"resumed at step {self.step}")

    def _checkpoint(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        flow, opt = self.flow.state_dict(), self.opt.state_dict()
        if self.device.type != "cpu":  # written as CPU tensors: a run resumes on any device
            flow, opt = _cpu(flow), _cpu(opt)
        state = {"config": self.config.to_dict(), "flow": flow, "optimizer": opt, "step": self.step,
                 "history": self.history}
        atomic_write_bytes(self.out / CHECKPOINT, _state_bytes(state))
        atomic_write_text(self.out / LOG, "".join(json.dumps(h) + "\n" for h in self.history))

    def train_step(self, batch) -> dict:
        cfg = self.config
        tb = batch_tensors(batch, self.codec, mask=cfg.flow.mask_grid is not None)
        if self.device.type != "cpu":
            tb = {k: v.to(self.device) for k, v in tb.items()}
        for g in self.opt.param_groups:
            g["lr"] = _lr(cfg, self.step)
        nll = -self.flow.log_prob(tb["y"], tb["features"]).mean() / tb["y"].shape[1]
        loss = nll
        rec = {"step": self.step, "nll_per_dim": nll.item(), "lr": self.opt.param_groups[0]["lr"]}
        if self.device.type != "cpu":
            rec["device"] = str(self.device)  # where this step ran (a run may resume on another device)
        if cfg.keypoint_bodies > 0 and (cfg.weight_2d > 0 or cfg.weight_3d > 0):
            k = min(cfg.keypoint_bodies, tb["y"].shape[0])
            f = tb["features"][:k]
            ys = [self.flow.mode(f)]
            if cfg.keypoint_samples:
                gen = torch.Generator().manual_seed(cfg.seed * 1_000_003 + self.step)
                ys.append(self.flow.sample(f, cfg.keypoint_samples, gen).reshape(-1, tb["y"].shape[1]))
            y = torch.cat(ys)
            reps = y.shape[0] // k
            l2d, l3d = keypoint_losses(self.model, self.codec, y, tb["kp_true"][:k].repeat(reps, 1, 1),
                                       tb["in_frame"][:k].repeat(reps, 1), tb["joints_cam"][:k].repeat(reps, 1, 1))
            loss = loss + cfg.weight_2d * l2d + cfg.weight_3d * l3d
            rec.update(kp2d=l2d.item(), kp3d_m=l3d.item())
        self.opt.zero_grad(set_to_none=True)
        rec["loss"] = loss.item()
        if not math.isfinite(rec["loss"]):
            rec["skipped"] = True  # a non-finite batch loss: no update (counted in the log)
            return rec
        loss.backward()
        norm = torch.nn.utils.clip_grad_norm_(self.flow.parameters(), cfg.grad_clip)
        if not torch.isfinite(norm):
            rec["skipped"] = True
            self.opt.zero_grad(set_to_none=True)
            return rec
        self.opt.step()
        return rec

    def run(self, max_seconds: float | None = None) -> dict:
        """Train until ``config.steps`` (or ``max_seconds`` have passed, checkpointed: a rerun
        continues). Returns a summary; writes ``weights.pt`` when the last step is done."""
        torch.set_num_threads(1)
        t0 = time.perf_counter()
        cfg = self.config
        while self.step < cfg.steps:
            ts = time.perf_counter()
            batch = self.draw(self.step)
            td = time.perf_counter()
            rec = self.train_step(batch)
            rec.update(data_s=td - ts, step_s=time.perf_counter() - td)
            self.history.append(rec)
            self.step += 1
            if self.step % 50 == 0 or self.step == cfg.steps:
                self.log(f"step {self.step}/{cfg.steps}: loss {rec['loss']:.3f} nll/dim {rec['nll_per_dim']:.3f} "
                         f"2d {rec.get('kp2d', float('nan')):.4f} 3d {rec.get('kp3d_m', float('nan')):.4f} m "
                         f"({rec['data_s']:.2f} s data, {rec['step_s']:.2f} s step)")
            if self.step % cfg.checkpoint_every == 0 or self.step == cfg.steps:
                self._checkpoint()
            if max_seconds is not None and time.perf_counter() - t0 > max_seconds:
                self._checkpoint()
                break
        done = self.step >= cfg.steps
        if done:
            save_weights(self.out / WEIGHTS, self.flow, cfg)
        return {"step": self.step, "done": done, "seconds": time.perf_counter() - t0}


def save_weights(path: pathlib.Path, flow: ConditionalFlow, cfg: TrainingConfig) -> None:
    """The flow's weights (float16 where that loses nothing measurable) and its config."""
    state = {k: (v.half() if v.is_floating_point() else v).cpu() for k, v in flow.state_dict().items()}
    atomic_write_bytes(path, _state_bytes({"flow_config": dataclasses.asdict(cfg.flow), "state": state,
                                           "training": cfg.to_dict()}))


def load_weights(path: str | pathlib.Path) -> ConditionalFlow:
    """A trained :class:`ConditionalFlow` (eval mode, float32) from ``save_weights``'s file."""
    d = torch.load(path, map_location="cpu", weights_only=False)
    fc = d["flow_config"]
    flow = ConditionalFlow(FlowConfig(**{**fc, "hidden": tuple(fc["hidden"])}))
    flow.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in d["state"].items()})
    return flow.eval()


def smoke_metrics(flow: ConditionalFlow, codec: TargetCodec, batch, num_samples: int = 16, seed: int = 0) -> dict:
    """Quick held-out numbers on one batch: NLL per dim, and the mode's and the best-of-S root
    depth and pose errors (radians, mean over joints) — for the training log, not the suites."""
    tb = batch_tensors(batch, codec, mask=flow.config.mask_grid is not None)
    dev = next(flow.parameters()).device
    tb = {k: v.to(dev) for k, v in tb.items()}
    with torch.no_grad():
        nll = float(-flow.log_prob(tb["y"], tb["features"]).mean() / tb["y"].shape[1])
        mode = codec.decode(flow.mode(tb["features"]), clamp_root=True)  # held-out metrics: no inf from a far draw
        truth = codec.decode(tb["y"])
        pose_err = (mode.pose - truth.pose).abs().mean().item()
        depth_err = (mode.root_cam[:, 2] - truth.root_cam[:, 2]).abs().mean().item()
        s = flow.sample(tb["features"], num_samples, torch.Generator().manual_seed(seed))
        dec = codec.decode(s.reshape(-1, s.shape[-1]), clamp_root=True)
        d = (dec.root_cam[:, 2].reshape(num_samples, -1) - truth.root_cam[None, :, 2]).abs()
    return {"nll_per_dim": nll, "mode_pose_mae_rad": pose_err, "mode_depth_mae_m": depth_err,
            "best_of_s_depth_mae_m": float(d.min(0).values.mean()), "num": int(np.asarray(batch.pose).shape[0])}
