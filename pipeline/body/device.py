"""Where the torch side computes: the CPU, or a CUDA GPU where there is one.

The contract (docs/conventions.md "Devices"): the estimators and sensor fusion take their inputs on
the CPU (numpy arrays, CPU tensors, CPU distributions) and return CPU results; they compute on
their body model's device (:attr:`pipeline.body.BodyModel.device`, chosen with
``BodyModel.on(torch_device(name))``). Inside, every tensor they make is made on that device, random
draws come from CPU generators and are then moved (the same seed gives the same draws on every
device), and what goes to numpy goes through the CPU. Everything else (the loop, σ_mesh, view
scoring, touch planning, the evaluation) stays on the CPU.

:func:`device_discipline` is the check that this holds without a GPU: inside it, a tensor made
without naming a device lands on PyTorch's "meta" device, and the first operation that mixes it
with a real tensor raises (tests/pipeline/body/test_device.py runs the estimators and fusion in it).
"""
from __future__ import annotations

import contextlib
import dataclasses
import weakref

import torch

class DeviceError(ValueError):
    """A torch device that cannot be used here (one line naming it)."""


def torch_device(name: str | torch.device | None) -> torch.device:
    """The device of ``name``: "cpu", "cuda" or "cuda:N" (an error where torch sees no CUDA GPU),
    "auto" (CUDA where there is a GPU, else the CPU) or None (the CPU)."""
    if name is None:
        return torch.device("cpu")
    if isinstance(name, torch.device):
        name = str(name)
    text = str(name).strip().lower()
    if text == "auto":
        text = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        dev = torch.device(text)
    except RuntimeError:
        raise DeviceError(f"torch device {name!r}: expected one of cpu, cuda, cuda:N, auto") from None
    if dev.type == "cpu":
        return dev
    if dev.type != "cuda":
        raise DeviceError(f"torch device {name!r}: expected one of cpu, cuda, cuda:N, auto")
    if not torch.cuda.is_available():
        raise DeviceError(f"torch device {name!r}: torch {torch.__version__} sees no CUDA GPU here "
                          f"(a CPU build of torch, or no driver); use cpu or auto")
    if dev.index is not None and dev.index >= torch.cuda.device_count():
        raise DeviceError(f"torch device {name!r}: only {torch.cuda.device_count()} CUDA device(s) here")
    # with its index ("cuda" == "cuda:0" is False in torch: one name per GPU, so one copy of each model)
    return dev if dev.index is not None else torch.device("cuda", torch.cuda.current_device())


_MODULES_ON: "weakref.WeakKeyDictionary[torch.nn.Module, dict]" = weakref.WeakKeyDictionary()


def module_on(module: torch.nn.Module, device: torch.device) -> torch.nn.Module:
    """``module`` on ``device``: itself where its parameters and buffers already are there, else a
    copy made once per module and device and kept while the module lives (the module itself is
    never moved: other holders keep using it where it is)."""
    tensors = list(module.parameters()) + list(module.buffers())
    if all(t.device == device for t in tensors):
        return module
    per = _MODULES_ON.setdefault(module, {})
    key = str(device)
    if key not in per:
        import copy

        per[key] = copy.deepcopy(module).to(device)
    return per[key]


def to_device(obj, device: torch.device):
    """``obj`` with its tensors on ``device``: a tensor, a :class:`torch.nn.Module` (see
    :func:`module_on`), a dataclass (its init fields moved, rebuilt with ``dataclasses.replace``),
    a list or tuple of those. Anything else (numbers, strings, dicts such as diagnostics) is kept
    as it is. Where nothing needs moving, ``obj`` itself is returned (the CPU path is unchanged)."""
    if isinstance(obj, torch.Tensor):
        return obj if obj.device == device else obj.to(device)
    if isinstance(obj, torch.nn.Module):
        return module_on(obj, device)
    if isinstance(obj, (list, tuple)) and not hasattr(obj, "_fields"):
        moved = [to_device(x, device) for x in obj]
        return obj if all(a is b for a, b in zip(moved, obj)) else type(obj)(moved)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        changes = {}
        for f in dataclasses.fields(obj):
            if not f.init:
                continue
            v = getattr(obj, f.name)
            m = to_device(v, device)
            if m is not v:
                changes[f.name] = m
        return dataclasses.replace(obj, **changes) if changes else obj
    return obj


def to_cpu(obj):
    """``to_device(obj, cpu)``: what an estimator or fusion hands back."""
    return to_device(obj, torch.device("cpu"))


def default_device(device: torch.device):
    """A context in which factory calls without a device make tensors on ``device`` (for code we do
    not own, e.g. Anny's, roma's and zuko's internals), or a no-op where that is the default already:
    ``torch.device(...)`` as a context routes every torch call through a Python function mode, which
    costs ~10-20 % of an Anny forward on the CPU, so the common case (the CPU, default device CPU)
    skips it."""
    if torch.get_default_device() == device:
        return contextlib.nullcontext()
    return torch.device(device)


@contextlib.contextmanager
def device_discipline():
    """Within: a tensor made without naming a device is made on the "meta" device (no data), so
    code that forgets its device fails at the first operation mixing it with a real tensor, even
    on a machine without a GPU. For tests; restores the default device on leaving."""
    before = torch.get_default_device()
    torch.set_default_device("meta")
    try:
        yield
    finally:
        torch.set_default_device(before)
