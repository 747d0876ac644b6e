"""``LoopConfig.to_record``: the loop's settings as the plain JSON an episode record stores."""
from __future__ import annotations

import dataclasses
import json

import numpy as np

from pipeline.loop.closed_loop import LoopConfig
from pipeline.sensing.detections import Support


def test_every_field_is_recorded_as_plain_json():
    cfg = LoopConfig(support_hint=Support("chair", 0.45, place_xy=(1.0, 2.0)), placed_start=("legs", "seat"),
                     touch_max_travel_m=np.float64(0.3), num_touches=5)
    rec = cfg.to_record()
    assert list(rec) == [f.name for f in dataclasses.fields(LoopConfig)]
    assert json.loads(json.dumps(rec)) == rec  # plain JSON, nothing lost on the way
    assert rec["placed_start"] == ["legs", "seat"] and rec["view_heights"] == [1.0, 1.15, 1.3]
    assert rec["support_hint"] == {"kind": "chair", "height_m": 0.45, "place_xy": [1.0, 2.0], "place_sigma_m": 0.1,
                                   "facing_xy": None, "facing_sigma_rad": 0.5}
    assert type(rec["touch_max_travel_m"]) is float and rec["num_touches"] == 5
    assert LoopConfig(support_hint="floor").to_record()["support_hint"] == "floor"
    assert LoopConfig().to_record()["support_hint"] is None
