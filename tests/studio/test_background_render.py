"""The report's RGB rendered in a child process while the loop runs (``studio.world.BackgroundRenderer``):
the same images as rendering them afterwards in this process (Workbench, the standing preset)."""
from __future__ import annotations

import copy
import dataclasses

import numpy as np

from pipeline.scene.spec import load_scene
from studio import world as worlds
from studio.scene_build import build_resolved


def test_background_renders_are_the_after_loop_renders(body_model):
    spec = load_scene("standing")
    spec = dataclasses.replace(spec, render=dataclasses.replace(spec.render, engine="workbench"))
    resolved = build_resolved(spec, body_model, "standing")
    bg = worlds.BackgroundRenderer()  # started before the scene exists, as the demo does
    bg.set_scene(resolved)
    try:
        world = worlds.RecordingSimWorld(resolved, body_model, on_capture=bg.submit)
        states = list(resolved.robot_states.values())
        for state in states[:2] + [states[0]]:
            world.capture(state)
        mine = [(s, copy.copy(o)) for s, o in world.captures]
        t = bg.collect(world.captures, body_model)
    finally:
        bg.close()
    assert t["fallback"] is None and len(world.captures) == 3
    worlds.render_captures(resolved, body_model, mine)
    for (_, a), (_, b) in zip(world.captures, mine):
        assert a.rgb.shape == (480, 640, 3) and a.rgb.std() > 5
        np.testing.assert_array_equal(a.rgb, b.rgb)
        assert "rgb_background" in a.timings


def test_a_renderer_closed_before_its_scene_leaves_no_process():
    bg = worlds.BackgroundRenderer()
    bg.close()
    assert not bg._proc.is_alive()
