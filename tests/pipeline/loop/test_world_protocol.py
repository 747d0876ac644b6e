"""The closed loop reads nothing from a world that ``pipeline.sensing.World`` does not declare:
an episode runs on a world built from the protocol alone (every member delegated to the simulated
world, nothing else reachable), as a real robot's driver would implement it."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.loop.episode import EpisodeOptions, episode_spec, set_up_episode
from pipeline.scene.resolve import resolve_scene
from pipeline.scene.robot_views import attach_robot
from pipeline.scene.sim_world import SimWorld
from pipeline.scene.spec import load_scene
from pipeline.sensing.world import World, protocol_members


class ProtocolOnlyWorld:
    """Exactly the protocol's members; any other attribute the loop reads is an AttributeError."""

    __slots__ = ("_sim", "calls")

    def __init__(self, sim: SimWorld):
        self._sim = sim
        self.calls: dict[str, int] = {}

    def _count(self, name: str) -> None:
        self.calls[name] = self.calls.get(name, 0) + 1

    @property
    def robot(self):
        return self._sim.robot

    @property
    def robot_state(self):
        return self._sim.robot_state

    @property
    def touch_standoff_m(self) -> float:
        return self._sim.touch_standoff_m

    @property
    def touch_travel_m(self) -> float:
        return self._sim.touch_travel_m

    def plan_view(self, eye, target):
        self._count("plan_view")
        return self._sim.plan_view(eye, target)

    def capture(self, state):
        self._count("capture")
        return self._sim.capture(state)

    def scan(self, rng, state=None):
        self._count("scan")
        return self._sim.scan(rng, state)

    def touch(self, point, approach, rng, state=None, free_joints=None, standoff_m=None, travel_m=None):
        self._count("touch")
        return self._sim.touch(point, approach, rng, state=state, free_joints=free_joints,
                               standoff_m=standoff_m, travel_m=travel_m)

    def obstacles(self):
        self._count("obstacles")
        return self._sim.obstacles()

    def map_meshes(self):
        self._count("map_meshes")
        return self._sim.map_meshes()


@pytest.fixture(scope="module")
def scene(body_model):
    spec = episode_spec(load_scene("standing"), start=0)
    resolved = resolve_scene(spec, body_model)
    return attach_robot(resolved)


def test_the_wrapper_declares_exactly_the_protocol():
    members = protocol_members(World)
    assert {"robot", "robot_state", "touch_standoff_m", "touch_travel_m", "plan_view", "capture", "scan", "touch",
            "obstacles", "map_meshes"} == set(members)
    own = {n for n in dir(ProtocolOnlyWorld) if not n.startswith("_")} - {"calls"}
    assert own == set(members)


def test_an_episode_runs_on_a_world_made_from_the_protocol_alone(scene, body_model):
    world = ProtocolOnlyWorld(SimWorld(scene, body_model))
    assert isinstance(world, World)
    setup = set_up_episode(scene, body_model, EpisodeOptions(num_samples=8, touches=1))
    ep = setup.run(world)
    assert [s.name for s in ep.stages] == ["initial", "camera", "touch", "lidar", "final"]
    # every kind of request went through the protocol
    # 24 directions x heights at each of 0.7, 1.4 and 2.0 m (LoopConfig.step_back "always")
    assert world.calls["capture"] >= 1 and world.calls["plan_view"] == 72
    # two scans: the start's localisation (the check of the start view's detection) and the LiDAR stage
    assert world.calls["touch"] == len(ep.contacts) >= 1 and world.calls["scan"] == 2
    assert world.calls["map_meshes"] >= 1
    gt = scene.body.joints[0].double().numpy()
    final = ep.stage("final").joints
    assert np.all(np.isfinite(final)) and np.linalg.norm(final - gt, axis=1).mean() < 0.5


def test_a_world_missing_a_member_is_not_a_world(scene, body_model):
    class NoTouch:
        robot = robot_state = None
        touch_standoff_m = touch_travel_m = 0.1

        def plan_view(self, eye, target): ...
        def capture(self, state): ...
        def scan(self, rng, state=None): ...
        def obstacles(self): ...
        def map_meshes(self): ...

    assert not isinstance(NoTouch(), World)
