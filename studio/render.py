"""RGB rendering with Cycles (CPU) or Workbench (imports bpy).

The image Blender writes is read back and returned as an array, so the files the dataset writer
produces carry no Blender metadata (dates, render times) and the same seed gives the same bytes.
"""
from __future__ import annotations

import os
import tempfile

import bpy
import cv2
import numpy as np

from pipeline.scene.spec import RenderSpec


GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI")  # in order of preference


def gpu_devices() -> tuple[str, list[str]]:
    """(backend, device names) of the first Cycles GPU backend with a device, or ("", [])."""
    prefs = bpy.context.preferences.addons["cycles"].preferences
    for backend in GPU_BACKENDS:
        try:
            prefs.compute_device_type = backend
        except TypeError:  # a backend this Blender build lacks
            continue
        prefs.get_devices()
        names = [d.name for d in prefs.devices if d.type == backend]
        if names:
            return backend, names
    prefs.compute_device_type = "NONE"
    return "", []


_CHOSEN: dict[str, str] = {}


def choose_device(device: str) -> str:
    """The Cycles device for a ``render.device`` setting: "CPU" or the GPU backend chosen (its
    devices enabled, the CPU not). "gpu" with no GPU raises RuntimeError naming the backends tried."""
    if device == "cpu":
        return "CPU"
    if device not in _CHOSEN:
        backend, names = gpu_devices()
        if not backend:
            if device == "gpu":
                raise RuntimeError(f"render.device: gpu: Cycles finds no GPU ({', '.join(GPU_BACKENDS)} tried); "
                                   f"use cpu or auto (got 'gpu')")
            _CHOSEN[device] = "CPU"
        else:
            prefs = bpy.context.preferences.addons["cycles"].preferences
            for d in prefs.devices:
                d.use = d.type == backend
            _CHOSEN[device] = backend
    return _CHOSEN[device]


def configure(render: RenderSpec, seed: int) -> None:
    scene = bpy.context.scene
    r = scene.render
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.image_settings.color_depth = "8"
    r.film_transparent = False
    r.use_persistent_data = True
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    if render.engine == "cycles":
        r.engine = "CYCLES"
        c = scene.cycles
        c.device = "GPU" if choose_device(render.device) != "CPU" else "CPU"
        c.samples = render.samples
        c.use_adaptive_sampling = render.adaptive_threshold > 0.0
        if c.use_adaptive_sampling:
            c.adaptive_threshold = render.adaptive_threshold
            c.adaptive_min_samples = 0  # Cycles' automatic minimum
        c.use_light_tree = render.light_tree
        c.seed = int(seed) % (2**31)
        c.use_animated_seed = False
        c.max_bounces = 3
        c.diffuse_bounces = 2
        c.glossy_bounces = 1
        c.transmission_bounces = 0
        c.volume_bounces = 0
        c.transparent_max_bounces = 2
        c.caustics_reflective = False
        c.caustics_refractive = False
        c.use_denoising = render.denoise
        if render.denoise:
            c.denoiser = "OPENIMAGEDENOISE"
            c.denoising_quality = render.denoise_quality.upper()
            c.denoising_prefilter = render.denoise_prefilter.upper()
        c.pixel_filter_type = "BLACKMAN_HARRIS"
        c.filter_width = 1.5
    else:
        r.engine = "BLENDER_WORKBENCH"
        shading = scene.display.shading
        shading.light = "STUDIO"
        shading.color_type = "MATERIAL"
        shading.show_shadows = True
        shading.show_cavity = False
        scene.display.render_aa = "8"


def render_rgb() -> np.ndarray:
    """Render the scene camera: (H, W, 3) uint8 sRGB."""
    scene = bpy.context.scene
    with tempfile.TemporaryDirectory(prefix="hmr_render_") as tmp:
        path = os.path.join(tmp, "rgb.png")
        scene.render.filepath = path
        bpy.ops.render.render(write_still=True)
        bgr = cv2.imread(path, cv2.IMREAD_COLOR)
    if bgr is None:
        raise RuntimeError("Blender did not write the render")
    return np.ascontiguousarray(bgr[:, :, ::-1])
