"""Benchmark: Cycles settings against image quality (issue 14, item 4) and the render device (item 5).

For each view of a scene it renders a reference (``--reference-samples``, 256 by default, OIDN on)
and then each candidate setting, and prints CPU seconds (process time: all of Cycles' threads) and
wall seconds per render, and the PSNR [dB] of the candidate against the reference (8-bit sRGB,
all pixels). The goal of the issue: PSNR >= 35 dB at <= 12 CPU-s per sample (BlenderProc: 17.9
CPU-s per sample on the default no-blanket config, measured in session 3).

    .venv/bin/python benchmarks/render_quality.py [--scene standing] [--views 2] [--device cpu|gpu|auto]
        [--reference-samples 256] [--settings 16:oidn,8:oidn,32:oidn:adaptive=0.05,16:oidn:no-light-tree]

A setting is ``SAMPLES[:oidn][:quality=high|balanced|fast][:prefilter=accurate|fast|none][:adaptive=T]
[:no-light-tree]`` (quality and prefilter: OpenImageDenoise's, Blender's defaults high / accurate). ``--device gpu`` on a machine with a
GPU is the GPU check of item 5 (the reference is then rendered on the GPU too).
"""
from __future__ import annotations

import argparse
import dataclasses
import resource
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1]))

from pipeline.body.model import BodyModel  # noqa: E402
from pipeline.scene.resolve import resolve_scene  # noqa: E402
from pipeline.scene.spec import RenderSpec, ViewSpec, load_scene  # noqa: E402

# the denoiser's options by their setting key (quality=, prefilter=), choices from RenderSpec's fields
DENOISER_OPTIONS = {f.name.removeprefix("denoise_"): f.metadata["choices"] for f in dataclasses.fields(RenderSpec)
                    if f.name in ("denoise_quality", "denoise_prefilter")}


def denoiser_option(part: str, text: str, flag: str) -> tuple[str, str] | None:
    """``quality=Q`` / ``prefilter=P`` -> (RenderSpec field, value); None for another part;
    ValueError naming ``flag``, the setting and the allowed values for a bad value."""
    key, sep, val = part.partition("=")
    if not sep or key not in DENOISER_OPTIONS:
        return None
    if val not in DENOISER_OPTIONS[key]:
        raise ValueError(f"{flag}: {text!r}: {key} must be one of {', '.join(DENOISER_OPTIONS[key])}, not {val!r}")
    return "denoise_" + key, val


DEFAULT_SETTINGS = "16:oidn,8:oidn,4:oidn,32:oidn:adaptive=0.05,16:oidn:no-light-tree,16"


def parse_setting(text: str, device: str) -> RenderSpec:
    """``SAMPLES[:oidn][:quality=Q][:prefilter=P][:adaptive=T][:no-light-tree]`` -> a RenderSpec (ValueError naming the part)."""
    parts = text.split(":")
    try:
        samples = int(parts[0])
    except ValueError:
        raise ValueError(f"--settings: {text!r}: the first part must be the sample count") from None
    kw = {"engine": "cycles", "samples": samples, "denoise": False, "device": device}
    for p in parts[1:]:
        if p == "oidn":
            kw["denoise"] = True
        elif p == "no-light-tree":
            kw["light_tree"] = False
        elif (opt := denoiser_option(p, text, "--settings")) is not None:
            kw[opt[0]] = opt[1]
        elif p.startswith("adaptive="):
            kw["adaptive_threshold"] = float(p.split("=", 1)[1])
        else:
            raise ValueError(f"--settings: {text!r}: unknown part {p!r} (oidn, quality=Q, prefilter=P, adaptive=T, no-light-tree)")
    return RenderSpec(**kw)


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    """PSNR [dB] of two uint8 images (inf where equal)."""
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="standing")
    ap.add_argument("--views", type=int, default=2)
    ap.add_argument("--device", default="cpu", choices=("cpu", "gpu", "auto"))
    ap.add_argument("--reference-samples", type=int, default=256)
    ap.add_argument("--settings", default=DEFAULT_SETTINGS)
    args = ap.parse_args()
    settings = [(s, parse_setting(s, args.device)) for s in args.settings.split(",") if s]

    from studio import blender_scene, render
    from studio.world import BlenderWorld

    spec = load_scene(args.scene)
    views = tuple(ViewSpec(name=f"v{i}", azimuth_deg=60.0 * i, height_m=(1.0, 1.2)[i % 2], distance_m=0.7)
                  for i in range(args.views))
    spec = dataclasses.replace(spec, views=views)
    model = BodyModel()
    resolved = resolve_scene(spec, model)
    world = BlenderWorld(resolved, model)
    device = render.choose_device(args.device)
    print(f"scene {spec.name}, {spec.camera.image_size[0]}x{spec.camera.image_size[1]}, {args.views} views, "
          f"Cycles device {device}")

    def shot(rs: RenderSpec, cam) -> tuple[np.ndarray, float, float]:
        render.configure(rs, resolved.spec.seed)
        blender_scene.set_camera(cam)
        c0, w0 = time.process_time(), time.perf_counter()
        img = render.render_rgb()
        return img, time.process_time() - c0, time.perf_counter() - w0

    rows = {name: [] for name, _ in settings}
    for v in views:
        cam = resolved.cameras[v.name]
        ref, rc, rw = shot(RenderSpec(engine="cycles", samples=args.reference_samples, denoise=True,
                                      device=args.device), cam)
        print(f"view {v.name}: reference {args.reference_samples} spp + OIDN: {rc:.1f} CPU-s, {rw:.1f} s wall")
        for name, rs in settings:
            img, c, w = shot(rs, cam)
            rows[name].append((c, w, psnr(img, ref)))
            print(f"  {name:32s} {c:6.2f} CPU-s {w:6.2f} s wall  PSNR {rows[name][-1][2]:5.2f} dB")
    print("\n| setting | CPU-s per render (median) | wall s (median) | PSNR dB (min over views) |")
    print("|---|---|---|---|")
    for name, r in rows.items():
        a = np.asarray(r)
        print(f"| {name} | {np.median(a[:, 0]):.2f} | {np.median(a[:, 1]):.2f} | {a[:, 2].min():.2f} |")
    print(f"peak memory (max RSS): {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024:.0f} MiB")


if __name__ == "__main__":
    main()
