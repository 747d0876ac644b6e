"""The torch device: choosing one, moving data, and the estimators computing where their body model
lives. No GPU here: ``device_discipline`` (a tensor made without naming its device lands on the
data-less "meta" device) shows that the code names its device everywhere, with identical numbers."""
from __future__ import annotations

import dataclasses

import pytest
import torch

from pipeline.body.device import DeviceError, device_discipline, module_on, to_device, torch_device
from pipeline.body.model import BodyParams

CPU = torch.device("cpu")
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA GPU is present")


def _equal(a: BodyParams, b: BodyParams) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.tensors(), b.tensors()))


def test_torch_device_names():
    assert torch_device(None) == CPU and torch_device("cpu") == CPU and torch_device(" CPU ") == CPU
    assert torch_device("auto") == torch.device("cuda" if torch.cuda.is_available() else "cpu")
    for bad in ("gpu", "tpu:0", "", "cuda:x"):
        with pytest.raises(DeviceError, match="expected one of cpu, cuda, cuda:N, auto"):
            torch_device(bad)


@no_cuda
def test_cuda_without_a_gpu_is_one_clear_error():
    with pytest.raises(DeviceError, match=r"torch device 'cuda': torch .* sees no CUDA GPU here"):
        torch_device("cuda")


def test_the_harness_catches_a_tensor_made_without_its_device():
    with device_discipline():
        stray = torch.zeros(3)
        assert stray.device.type == "meta"
        with pytest.raises(RuntimeError):
            torch.ones(3, device="cpu") + stray
    assert torch.zeros(1).device == CPU  # the default is restored


def test_to_device_keeps_what_is_already_there_and_moves_the_rest():
    p = BodyParams.neutral(2)
    assert to_device(p, CPU) is p and to_device([p, 3], CPU)[0] is p
    meta = to_device(p, torch.device("meta"))
    assert meta is not p and all(t.device.type == "meta" for t in meta.tensors())
    assert all(t.device == CPU for t in p.tensors())  # the original is untouched
    lin = torch.nn.Linear(2, 2)
    assert module_on(lin, CPU) is lin
    m = module_on(lin, torch.device("meta"))
    assert m is not lin and m.weight.device.type == "meta" and lin.weight.device == CPU
    assert module_on(lin, torch.device("meta")) is m  # one copy per module and device


def test_the_body_model_names_its_device(body_model):
    assert body_model.device == CPU and body_model.on("cpu") is body_model and body_model.on(None) is body_model
    g = torch.Generator().manual_seed(0)
    p = BodyParams(0.3 * torch.randn(3, 19, 3, generator=g), torch.randn(3, 3, generator=g),
                   torch.randn(3, 3, generator=g), torch.rand(3, 6, generator=g))

    def run():
        q = BodyParams(*(t.clone().requires_grad_(True) for t in p.tensors()))
        out = body_model(q)
        (out.vertices.square().sum() + out.joints.sum() + out.keypoints.sum()).backward()
        return out, q.pose.grad

    a, ga = run()
    with device_discipline():
        b, gb = run()
    assert torch.equal(a.vertices, b.vertices) and torch.equal(a.joints, b.joints) and torch.equal(ga, gb)


@pytest.fixture(scope="module")
def views(body_model):
    from pipeline.estimation.conformance import standing_views

    return standing_views(body_model)


def _quick_fit(model, **kw):
    from pipeline.estimation.estimator import CameraEstimator, EstimatorConfig
    from pipeline.estimation.prior import default_pose_prior

    return CameraEstimator(model, prior=default_pose_prior("standing"),
                           config=EstimatorConfig(global_iters=5, coarse_iters=5, lbfgs_iters=8), **kw)


def _same_distribution(a, b):
    assert type(a) is type(b)
    assert _equal(a.samples, b.samples) and _equal(a.ml, b.ml)
    assert all(t.device == CPU for t in a.samples.tensors() + b.samples.tensors())
    if hasattr(a, "precision"):
        assert torch.equal(a.precision, b.precision)


def test_the_camera_estimator_computes_on_its_models_device(body_model, views):
    from pipeline.sensing.detections import Detection2D, Support

    evs, _ = views
    est = _quick_fit(body_model)
    assert est.device == CPU
    chair = Support("chair", 0.45, place_xy=(0.1, 0.2), facing_xy=(0.0, -1.0))
    start = BodyParams.neutral(1)
    det0 = evs[0].detection
    nobody = dataclasses.replace(evs[0], detection=Detection2D.empty(det0.detector, det0.image_size))
    for ev, kw in ((evs[0], {"support_hint": "floor"}), (evs, {"support_hint": chair}),
                   (evs[0], {"init": start, "support_hint": "floor"}), (nobody, {"init": start, "support_hint": "floor"}),
                   (nobody, {})):
        a = est.fit(ev, num_samples=6, seed=2, **kw)
        with device_discipline():
            b = est.fit(ev, num_samples=6, seed=2, **kw)
        _same_distribution(a, b)


def test_the_learned_estimator_computes_on_its_models_device(body_model, views):
    from pipeline.estimation.learned import LearnedEstimator

    evs, _ = views
    for kw in ({"refine_views": None}, {"refine_views": _quick_fit(body_model)},
               {"refine_views": _quick_fit(body_model), "flow_prior_weight": 1.0}):
        est = LearnedEstimator(body_model, **kw)
        for ev in (evs[0], evs):
            a = est.fit(ev, support_hint="floor", num_samples=6, seed=1)
            with device_discipline():
                b = est.fit(ev, support_hint="floor", num_samples=6, seed=1)
                drawn = b.draw(3, seed=4)
            _same_distribution(a, b)
            assert _equal(drawn, a.draw(3, seed=4))


def test_an_episode_refuses_an_unknown_torch_device():
    from pipeline.loop.episode import EpisodeOptions
    from pipeline.parsing import SpecError

    assert EpisodeOptions(torch_device="cpu").torch_device == "cpu"
    with pytest.raises(SpecError, match="torch_device: torch device 'tpu'"):
        EpisodeOptions(torch_device="tpu")


def test_training_computes_on_its_device_and_writes_cpu_tensors(tmp_path, body_model):
    from pipeline.estimation.flow import FlowConfig
    from pipeline.estimation.training import CHECKPOINT, WEIGHTS, Trainer, TrainingConfig, load_weights, smoke_metrics
    from pipeline.estimation.training_data import TrainingDataConfig, TrainingDataGenerator

    gen = TrainingDataGenerator(TrainingDataConfig(bodies_per_batch=2, views_per_body=4))
    cfg = TrainingConfig(steps=3, keypoint_bodies=2, keypoint_samples=1, checkpoint_every=2, warmup=1,
                         flow=FlowConfig(transforms=2, hidden=(16,), context=8, context_hidden=16))

    batches = [gen.generate(50 + k) for k in range(3)] + [gen.generate(7)]  # the data are CPU-side: drawn outside

    def train(out):
        tr = Trainer(out, cfg, lambda k: batches[k], model=body_model, log=lambda m: None, device="cpu")
        tr.run()
        return tr

    a = train(tmp_path / "a")
    with device_discipline():
        b = train(tmp_path / "b")
        held = smoke_metrics(b.flow, b.codec, batches[3])
    assert held == smoke_metrics(a.flow, a.codec, batches[3])
    for k, v in a.flow.state_dict().items():
        assert torch.equal(v, b.flow.state_dict()[k]), k
    assert (tmp_path / "a" / WEIGHTS).read_bytes() == (tmp_path / "b" / WEIGHTS).read_bytes()
    ca, cb = (torch.load(tmp_path / d / CHECKPOINT, weights_only=False) for d in "ab")  # (its log holds timings)
    for k, v in ca["flow"].items():
        assert torch.equal(v, cb["flow"][k]) and cb["flow"][k].device == CPU, k
    for i, st in ca["optimizer"]["state"].items():
        assert all(torch.equal(v, cb["optimizer"]["state"][i][n]) for n, v in st.items()), i
    assert next(load_weights(tmp_path / "b" / WEIGHTS).parameters()).device == CPU


@no_cuda
def test_the_commands_refuse_cuda_without_a_gpu_and_write_nothing(tmp_path, capsys):
    from studio.cli import main

    for argv in (["demo", "--out", str(tmp_path / "d")],
                 ["evaluate", "occlusion", "--quick", "--out", str(tmp_path / "e")],
                 ["train-estimator", "--out", str(tmp_path / "t"), "--steps", "1"]):
        assert main(argv + ["--torch-device", "cuda"]) == 2, argv
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "--torch-device: torch device 'cuda'" in err[0] and "no CUDA GPU" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_a_runs_record_names_its_device_only_off_the_cpu(tmp_path):
    import json

    from studio.evaluate import RunConfig, RunError, _run_check

    cpu = RunConfig("occlusion", quick=True)
    assert "torch_device" not in cpu.to_dict()  # a CPU run's run.json is what it was before the key
    assert RunConfig.from_dict(cpu.to_dict()) == cpu
    gpu = dataclasses.replace(cpu, torch_device="cuda:0")
    assert gpu.to_dict()["torch_device"] == "cuda:0" and RunConfig.from_dict(gpu.to_dict()) == gpu
    p = tmp_path / "run.json"
    p.write_text(json.dumps(gpu.to_dict()))
    _run_check(tmp_path, gpu)(p)  # the same device resumes
    with pytest.raises(RunError, match="torch_device was 'cuda:0', now 'cpu'"):
        _run_check(tmp_path, cpu)(p)
    p.write_text(json.dumps(cpu.to_dict()))
    _run_check(tmp_path, cpu)(p)
