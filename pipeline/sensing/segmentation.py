"""Person masks an estimator may use: a simulated segmenter with a real segmenter's errors, and
mediapipe's selfie segmentation (a real, pretrained model) on the RGB image.

An estimator never sees the ground-truth silhouette. ``SimulatedSegmenter`` reads the ground-truth
instance pass and degrades it the way a coarse CNN segmenter errs (docs/detectors.md, "Person
masks"):

* it works at a coarse output stride (``stride_px``) on a blurred field and upsamples it, so fine
  structure (fingers, a thin gap between the legs) is lost and the contour is smooth;
* a global erosion or dilation of up to ``boundary_px`` (drawn per image) and a low-frequency
  random displacement of the contour (``wobble_px``, correlated over ``wobble_scale_px``), both for
  a person seen in at least ``reference_area_px`` pixels and shrinking with the person's size below
  it (by sqrt(area / reference_area_px), at least 0.25: a segmenter's contour error scales with the
  object, as an ROI-mask network's fixed-size mask does);
* with probability ``bleed_probability`` the segmenter takes a blanket region that touches the person
  for part of the person (up to ``bleed_px`` beyond the person's contour);
* a person with fewer than ``min_area_px`` pixels is not found (an empty mask).

The occluder mask (pixels where the person may lie hidden behind something) is what the robot knows
without a segmenter: its own body (from its kinematics) and the mapped furniture; here they are read
from the instance pass's robot and furniture pixels, which are the projections of the robot model and
the map except where the person stands in front of them (a stated approximation). A blanket is not in
the map: ``SimulatedSegmenter.occluders`` adds the blanket as a second, equally degraded object mask
(a real object segmenter: COCO-Stuff has a "blanket" class). A real segmenter's run
(``SelfieSegmenter``) gets the robot and the map only: no blanket mask, nothing from the ground truth.
"""
from __future__ import annotations

import dataclasses
import os
import sys

import numpy as np
from scipy import ndimage

from pipeline.visibility.ground_truth import INSTANCE_IDS

_KNOWN_OCCLUDERS = (INSTANCE_IDS["robot"], INSTANCE_IDS["furniture"])


def known_occluders(observation) -> np.ndarray:
    """(H, W) bool: the robot's own body and the mapped furniture in the view (what the robot's
    kinematics and map give; read from the instance pass, see the module docstring)."""
    if observation.gt is None:
        raise ValueError("known_occluders needs the observation's instance pass (the robot's self-model and map)")
    return np.isin(observation.gt.instance, _KNOWN_OCCLUDERS)


@dataclasses.dataclass
class SimulatedSegmenter:
    """A person segmenter's output, simulated from the ground truth with a coarse CNN's errors.

    stride_px:          output stride of the simulated network [px]: the mask is made on a grid this
                        much coarser than the image and upsampled bilinearly before thresholding
    boundary_px:        the contour moves out (dilation) or in (erosion) by U(-b, b) px per image
    wobble_px:          std of a smooth random displacement of the contour [px]
    wobble_scale_px:    correlation length of that displacement [px]
    bleed_probability:  probability per image that a blanket region touching the person is taken as
                        person, up to ``bleed_px`` beyond the person's contour
    reference_area_px:  person area [px] at and above which the boundary errors are full size
    min_area_px:        a person seen in fewer pixels is not found (empty mask)
    seed:               the n-th call uses ``np.random.default_rng([seed, n, 7])`` (a stream apart from
                        the detector's, which uses ``[seed, n]``)
    """

    stride_px: int = 4
    boundary_px: float = 6.0
    wobble_px: float = 4.0
    wobble_scale_px: float = 40.0
    bleed_probability: float = 0.3
    bleed_px: float = 25.0
    reference_area_px: float = 60000.0
    min_area_px: int = 300
    seed: int = 0
    name: str = "simulated-segmenter"

    def __post_init__(self):
        if int(self.stride_px) < 1:
            raise ValueError(f"SimulatedSegmenter: stride_px must be >= 1, got {self.stride_px!r}")
        for key in ("boundary_px", "wobble_px", "bleed_px"):
            if not float(getattr(self, key)) >= 0:
                raise ValueError(f"SimulatedSegmenter: {key} must be >= 0, got {getattr(self, key)!r}")
        if not (0.0 <= float(self.bleed_probability) <= 1.0):
            raise ValueError(f"SimulatedSegmenter: bleed_probability must lie in [0, 1], got {self.bleed_probability!r}")
        if float(self.wobble_scale_px) <= 0:
            raise ValueError(f"SimulatedSegmenter: wobble_scale_px must be > 0, got {self.wobble_scale_px!r}")
        self._calls = 0

    def _rng(self, rng):
        if rng is None:
            rng = np.random.default_rng([self.seed, self._calls, 7])
            self._calls += 1
        return rng

    def degrade(self, mask: np.ndarray, rng: np.random.Generator, extra: np.ndarray | None = None) -> np.ndarray:
        """(H, W) bool ``mask`` -> (H, W) bool as the simulated network would output it. ``extra``
        (H, W) bool: pixels that may bleed into the mask (a blanket on the person)."""
        mask = np.asarray(mask, dtype=bool)
        H, W = mask.shape
        # everything drawn up front: the stream does not depend on the image content
        grow = rng.uniform(-self.boundary_px, self.boundary_px)
        bleed = rng.random() < self.bleed_probability
        s = int(self.stride_px)
        gh, gw = -(-H // s), -(-W // s)
        cells = max(2, int(round(max(H, W) / self.wobble_scale_px)) + 1)
        coarse_noise = rng.standard_normal((cells, cells))
        if mask.sum() < self.min_area_px:
            return np.zeros_like(mask)
        size = float(np.clip(np.sqrt(mask.sum() / self.reference_area_px), 0.25, 1.0))
        grow *= size
        m = mask.copy()
        if bleed and extra is not None and self.bleed_px > 0:
            near = ndimage.distance_transform_edt(~mask) <= self.bleed_px
            m |= np.asarray(extra, dtype=bool) & near
        # signed distance to the contour [px], positive inside
        sd = ndimage.distance_transform_edt(m) - ndimage.distance_transform_edt(~m)
        # smooth contour displacement field, resampled to the image
        zoom = (H / cells, W / cells)
        wobble = ndimage.zoom(coarse_noise, zoom, order=3, mode="nearest")[:H, :W] * (self.wobble_px * size)
        field = sd + grow + wobble
        # the network's coarse output: average the field over stride cells, upsample bilinearly
        pad = np.pad(field, ((0, gh * s - H), (0, gw * s - W)), mode="edge")
        low = pad.reshape(gh, s, gw, s).mean(axis=(1, 3))
        up = ndimage.zoom(low, (gh * s / gh, gw * s / gw), order=1, mode="nearest")[:H, :W]
        out = up > 0
        if out.sum() < self.min_area_px:
            return np.zeros_like(mask)
        return out

    def segment(self, observation, rng: np.random.Generator | None = None) -> np.ndarray:
        """(H, W) bool person mask of ``observation`` (needs its ground-truth instance pass)."""
        rng = self._rng(rng)
        if observation.gt is None:
            raise ValueError("SimulatedSegmenter needs the observation's ground-truth instance pass")
        inst = observation.gt.instance
        return self.degrade(inst == INSTANCE_IDS["human"], rng, extra=inst == INSTANCE_IDS["blanket"])

    def occluders(self, observation, rng: np.random.Generator | None = None) -> np.ndarray:
        """(H, W) bool: the robot and the mapped furniture, plus a degraded blanket mask."""
        rng = self._rng(rng)
        known = known_occluders(observation)
        blanket = observation.gt.instance == INSTANCE_IDS["blanket"]
        if not blanket.any():
            return known
        return known | self.degrade(blanket, rng)


class SelfieSegmenter:
    """mediapipe's selfie-segmentation model (a real, pretrained segmenter that ships in the
    ``blazepose`` extra's wheel) on ``observation.rgb``: person where its score exceeds ``threshold``.

    model_selection: 1 = the landscape 144x256 model (default: our 4:3 images; better on the lying
                     renders measured in docs/detectors.md), 0 = the general 256x256 model
    Occluders: the robot and the map only (``known_occluders``), nothing from a ground truth.
    """

    name = "selfie-segmentation"

    def __init__(self, threshold: float = 0.5, model_selection: int = 1):
        from pipeline.sensing.blazepose import _import_mediapipe, track_graph_owner

        if not (0.0 < float(threshold) < 1.0):
            raise ValueError(f"SelfieSegmenter: threshold must lie in (0, 1), got {threshold!r}")
        if model_selection not in (0, 1):
            raise ValueError(f"SelfieSegmenter: model_selection must be 0 or 1, got {model_selection!r}")
        self.threshold = float(threshold)
        self.model_selection = int(model_selection)
        self._mp = _import_mediapipe()
        name = "selfie_segmentation.tflite" if model_selection == 0 else "selfie_segmentation_landscape.tflite"
        path = os.path.join(os.path.dirname(self._mp.__file__), "modules", "selfie_segmentation", name)
        if not os.path.isfile(path):
            raise ValueError(f"SelfieSegmenter: the mediapipe wheel lacks {path}")
        self._graph = None
        track_graph_owner(self)

    def scores(self, rgb: np.ndarray) -> np.ndarray:
        """(H, W) float32 person score in [0, 1] of an (H, W, 3) uint8 RGB image."""
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"SelfieSegmenter: rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        if self._graph is None:
            self._graph = self._mp.solutions.selfie_segmentation.SelfieSegmentation(model_selection=self.model_selection)
        res = self._graph.process(np.ascontiguousarray(rgb))
        return np.asarray(res.segmentation_mask, dtype=np.float32)

    def segment(self, observation, rng=None) -> np.ndarray:
        return self.scores(observation.rgb) > self.threshold

    def occluders(self, observation, rng=None) -> np.ndarray | None:
        """The robot and the map (None where the observation carries no instance pass to read them from)."""
        return known_occluders(observation) if observation.gt is not None else None

    def close(self) -> None:
        if self._graph is not None:
            self._graph.close()
            self._graph = None

    def __del__(self):
        if sys.is_finalizing():  # closed by the atexit hook already; a close now would hang
            return
        try:
            self.close()
        except Exception:  # pragma: no cover - a half-built object
            pass
