"""Every library pose rests on its support: no floating, no sinking."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from pipeline.scene import placement as plc
from pipeline.body import pose_library
from pipeline.body.model import BodyParams

PHENOTYPES = {"neutral": [0.5] * 6, "tall_heavy": [0.2, 0.6, 0.7, 0.8, 0.9, 0.5], "short_light": [0.9, 0.6, 0.3, 0.2, 0.15, 0.5]}


@pytest.fixture(scope="module")
def bodies(body_model):
    model = body_model
    lib = pose_library.load_pose_library()
    names = sorted(lib)
    out = {}
    for ph_name, ph in PHENOTYPES.items():
        p = BodyParams.neutral(len(names))
        p.pose = torch.stack([lib[n].angles for n in names]).float()
        p.phenotype = torch.tensor([ph] * len(names))
        with torch.no_grad():
            v = model(p).vertices.double().numpy()
        for i, n in enumerate(names):
            out[(ph_name, n)] = (lib[n], v[i])
    return model, out


def test_every_pose_rests_on_its_support(bodies):
    model, items = bodies
    report = []
    for (ph, name), (entry, v) in items.items():
        yaw = math.radians(30.0)
        if entry.group == "standing":
            p = plc.place_on_floor(v, (0.5, -0.2), yaw)
        elif entry.group == "sitting":
            p = plc.place_on_chair(v, model.vertex_parts, (0.5, -0.2), yaw)
        else:
            p = plc.place_on_bed(v, (0.5, -0.2), yaw)
        w = p.to_world(v)
        gap = plc.support_gap(w, model.vertex_parts, p)
        pen = plc.penetration_depth(w, p)
        report.append((ph, name, gap, pen))
        assert abs(gap) < 1e-6, (ph, name, gap)
        assert pen < 0.015, (ph, name, pen)
        if entry.group == "sitting":  # 'auto' seat height: the feet reach the floor
            feet = w[np.isin(model.vertex_parts, plc.FOOT_PARTS)]
            assert abs(feet[:, 2].min()) < 1e-6, (ph, name)
        if entry.group == "standing":
            assert abs(w[:, 2].min()) < 1e-6


def test_fixed_seat_too_low_is_refused(bodies):
    model, items = bodies
    entry, v = items[("neutral", "sitting/upright")]
    with pytest.raises(plc.PlacementError, match="seat_height"):
        plc.place_on_chair(v, model.vertex_parts, (0, 0), 0.0, seat_height=0.2)


def test_box_geometry():
    b = plc.Box("b", (1.0, 2.0, 0.5), (0.2, 0.4, 1.0), yaw_rad=math.pi / 2)
    v, f = b.triangles()
    assert v.shape == (8, 3) and f.shape == (12, 3)
    assert np.allclose(v.min(0), [0.8, 1.9, 0.0]) and np.allclose(v.max(0), [1.2, 2.1, 1.0])
    assert b.inside_depth(np.array([[1.0, 2.0, 0.5], [5, 5, 5]])).tolist() == pytest.approx([0.1, -4.0])
