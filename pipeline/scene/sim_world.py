"""The simulated world without Blender: a resolved scene with its robot, observed through exact
ray-cast ground truth (no RGB), scanned by the simulated LiDAR and touched by the simulated palm.

Implements :class:`pipeline.sensing.World`. :class:`studio.world.BlenderWorld` adds the
rendered RGB on top; evaluations that need no image (the simulated detector reads the ground
truth) run on this class alone, at ray-casting speed.
"""
from __future__ import annotations

import numpy as np

from pipeline.visibility import ground_truth as gtm
from pipeline.body.model import BodyModel
from pipeline.camera import Camera, Intrinsics
from pipeline.sensing.world import Observation
from pipeline.visibility.raycast import RayCaster
from pipeline.scene.resolve import ResolvedScene
from pipeline.scene.robot_views import scene_with_robot


class SimWorld:
    """``observe(camera)`` gives ground truth with a black image; ``robot_state`` poses the robot."""

    def __init__(self, resolved: ResolvedScene, body_model: BodyModel):
        self.resolved = resolved
        self.body_model = body_model
        self.robot = resolved.robot
        self.robot_state = None
        self._obstacles = None
        if self.robot is not None:
            self.set_robot_state(resolved.robot_states[resolved.spec.views[0].name])
        else:
            self.geometry = scene_with_robot(resolved, None)

    @property
    def caster(self) -> RayCaster:
        return self.geometry.caster

    @property
    def instance_ids(self) -> list[int]:
        return self.geometry.instance_ids

    @property
    def intrinsics(self) -> Intrinsics:
        spec = self.resolved.spec
        return Intrinsics.from_hfov(spec.camera.image_size[0], spec.camera.image_size[1], spec.camera.hfov_rad)

    @property
    def touch_standoff_m(self) -> float:
        """The palm starts its guarded move this far before a touch target [m] (``touch.standoff_m``)."""
        return self.resolved.spec.touch.standoff_m

    @property
    def touch_travel_m(self) -> float:
        """The palm moves at most this far along its approach [m] (``touch.max_travel_m``)."""
        return self.resolved.spec.touch.max_travel_m

    def set_robot_state(self, state) -> None:
        """Pose the robot (the ray-cast geometry) at ``state``."""
        self.robot_state = state
        self.geometry = scene_with_robot(self.resolved, state)

    def obstacles(self):
        """The IK's collision obstacles: the person, furniture, blanket, floor and walls (cached)."""
        from pipeline.scene.robot_views import obstacles_for

        if self._obstacles is None:
            self._obstacles = obstacles_for(self.resolved)
        return self._obstacles

    def plan_view(self, eye: np.ndarray, target: np.ndarray):
        """Camera IK for a viewpoint against the static scene (the robot's map and the person it
        sees); the arm poses of the description are tried as for scene views."""
        from pipeline.scene.robot_views import camera_arms, solve_view

        arms = camera_arms(self.robot, dict(self.robot.stow_state().joints))
        return solve_view(self.resolved, self.robot, eye, target, self.obstacles(), arms, self.intrinsics)

    def capture(self, state) -> Observation:
        """Move the robot to ``state`` and take an image with its head camera."""
        self.set_robot_state(state)
        return self.observe(self.robot.camera(state, self.intrinsics))

    def map_meshes(self) -> list:
        """The static surroundings the robot knows (furniture, room, blanket): not the person."""
        return [(m.name, m.vertices, m.faces) for i, m in enumerate(self.resolved.meshes) if i != self.resolved.human_index]

    def observe_view(self, name: str) -> Observation:
        """The robot takes view ``name`` of the scene (its solved state) and the camera looks."""
        if self.robot is not None:
            self.set_robot_state(self.resolved.robot_states[name])
        return self.observe(self.resolved.cameras[name])

    def scan(self, rng: np.random.Generator, state=None):
        """A 2D LiDAR scan from the robot's base sensor at ``state`` (default: its current state).

        Beams hit everything but the base itself (the sensor sits in a notch of the base)."""
        from pipeline.scene.sensors import simulate_scan

        state = state or self.robot_state
        geo = scene_with_robot(self.resolved, state, exclude_links=("base_link",))
        return simulate_scan(geo.caster, geo.instance_ids, self.robot.world_from_lidar(state), self.resolved.spec.lidar, rng)

    def touch(self, point: np.ndarray, approach: np.ndarray, rng: np.random.Generator, state=None, free_joints=None,
              standoff_m: float | None = None, travel_m: float | None = None):
        """Drive the palm to ``point`` along ``approach`` (unit, into the surface) from ``state``.

        The touch IK may move only ``free_joints`` (default: the arm; the base stays where the camera
        step put it). The guarded move starts ``standoff_m`` before the point (default
        ``touch.standoff_m``) and travels at most ``travel_m`` (default ``touch.max_travel_m``); the
        palm is a disc of ``pipeline.scene.sensors.PALM_RADIUS_M``. Returns (TouchContact,
        IKResult); the robot is left posed at the touch."""
        from pipeline.sensing.measurements import TouchContact
        from pipeline.robot.ik import touch_ik
        from pipeline.scene.sensors import simulate_touch

        state = state or self.robot_state
        spec = self.resolved.spec.touch
        standoff = spec.standoff_m if standoff_m is None else _positive("standoff_m", standoff_m)
        travel = spec.max_travel_m if travel_m is None else _positive("travel_m", travel_m)
        approach = np.asarray(approach, dtype=np.float64)
        approach = approach / np.linalg.norm(approach)
        kwargs = {} if free_joints is None else {"free_joints": tuple(free_joints)}
        ik = touch_ik(self.robot, np.asarray(point, dtype=np.float64), approach, standoff_m=standoff,
                      obstacles=self.obstacles(), start=state, **kwargs)
        if not ik.success:
            nan = np.full(3, np.nan)
            return TouchContact(False, f"IK: {ik.reason}", nan, nan, approach, 0.0), ik
        self.set_robot_state(ik.state)
        palm = self.robot.world_from_palm(ik.state)[:3, 3]
        # the palm moves along its own approach axis (within the IK's approach cone of the request)
        axis = self.robot.palm_approach(ik.state)
        geo = scene_with_robot(self.resolved, ik.state, exclude_links=self.robot.hand_links)
        return simulate_touch(geo.caster, geo.instance_ids, palm, axis, spec, rng, max_travel_m=travel), ik

    def observe(self, camera: Camera) -> Observation:
        """Ground truth only (black RGB): what the simulated detector and segmenter read."""
        import time

        t0 = time.perf_counter()
        obs = self.ground_truth(camera)
        obs.timings = {"rgb": 0.0, "gt": time.perf_counter() - t0}
        return obs

    def ground_truth(self, camera: Camera) -> Observation:
        """Exact passes, vertex visibility and joint/keypoint flags (no rendering), robot included."""
        return ground_truth_observation(self.resolved, camera, self.caster, self.instance_ids,
                                        self.body_model.face_parts)


def ground_truth_observation(resolved: ResolvedScene, camera: Camera, caster: RayCaster, instance_ids: list[int],
                             face_parts: np.ndarray) -> Observation:
    """An :class:`Observation` of ``resolved`` from ``camera`` by ray casting ``caster`` (whose mesh i
    has instance id ``instance_ids[i]``; the human is ``resolved.human_index``): black RGB, exact
    passes, (V,) vertex visibility, flags of the 17 joints and the 17 COCO keypoints."""
    human = resolved.human_index
    images = gtm.render_passes(camera, caster, instance_ids, human, face_parts)
    verts = resolved.human_vertices
    vis = gtm.vertex_visibility(camera, caster, verts)
    joints = gtm.point_flags(camera, caster, resolved.body.joints[0].double().numpy(), human, verts)
    kps = gtm.point_flags(camera, caster, resolved.body.keypoints[0].double().numpy(), human, verts)
    h, w = images.depth.shape
    return Observation(
        rgb=np.zeros((h, w, 3), np.uint8), camera=camera, gt=images,
        vertex_visibility=vis, joints=joints, keypoints=kps,
    )


def _positive(key: str, value) -> float:
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"touch: {key} must be a positive number of metres (got {value!r})")
    return v
