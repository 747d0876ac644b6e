"""The Blender world: a resolved scene built in Blender, observed from any camera (imports bpy).

:class:`BlenderWorld` is a :class:`pipeline.scene.sim_world.SimWorld` (exact ray-cast ground truth, the
robot's LiDAR and touch, the ``pipeline.sensing.World`` boundary) that also renders RGB
with Cycles or Workbench; the robot's Blender objects are posed with it (its arm can enter the
camera's view).

Pixels only where a consumer reads them: :func:`needs_pixels` says whether a detector reads RGB
(all but the simulated one, which reads the ground-truth passes). An episode whose detector does
not runs on a :class:`RecordingSimWorld` (ray casts only: no Blender on the loop's critical path);
:func:`render_captures` then renders the RGB of its captures for the report's figures, after the
loop, with Blender (Workbench by default).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.appearance import clothing_fields, face_regions
from pipeline.body.model import BodyModel, BodyParams
from pipeline.camera import Camera
from pipeline.sensing.world import Observation
from pipeline.scene.resolve import ResolvedScene
from pipeline.scene.robot_views import robot_scene_meshes
from studio import blender_scene, render
from pipeline.scene.sim_world import SimWorld


class BlenderWorld(SimWorld):
    """Build once, then ``observe(camera)`` as often as needed (the scene stays loaded)."""

    def __init__(self, resolved: ResolvedScene, body_model: BodyModel):
        regions, fields = self._regions(resolved, body_model)
        self.objects = blender_scene.build_scene(resolved, regions, fields)
        render.configure(resolved.spec.render, resolved.spec.seed)
        self.robot_objects: dict = {}
        if resolved.robot is not None:
            self.robot = resolved.robot
            self.resolved = resolved
            self.robot_objects = blender_scene.add_robot(self._robot_link_meshes())
        super().__init__(resolved, body_model)

    def _robot_link_meshes(self) -> dict:
        """Robot link triangles in each link's own frame, for Blender objects posed by the FK."""
        state = self.robot.stow_state()
        fk = self.robot.fk(state)
        r = self.resolved.spec.robot
        out: dict[str, list] = {}
        for m in robot_scene_meshes(self.robot, state, r.color, r.accent_color):
            link = m.name.split("/", 1)[1]
            link_from_world = np.linalg.inv(fk[link])
            v = m.vertices @ link_from_world[:3, :3].T + link_from_world[:3, 3]
            out.setdefault(link, []).append((v, m.faces, m.color))
        return out

    def set_robot_state(self, state) -> None:
        """Pose the robot (Blender objects and the ray-cast geometry) at ``state``."""
        super().set_robot_state(state)
        blender_scene.pose_robot(self.robot_objects, self.robot.fk(state))

    @staticmethod
    def _regions(resolved: ResolvedScene, model: BodyModel) -> tuple[np.ndarray, dict]:
        """Clothing regions from the rest-pose body of this phenotype (they follow the pose)."""
        rest = BodyParams.neutral(1)
        rest.phenotype = resolved.params.phenotype
        with torch.no_grad():
            out = model(rest)
        v = out.vertices[0].double().numpy()
        joints = skeleton.joints_by_name(out.joints[0])
        return face_regions(v, model.faces, model.face_parts, joints), clothing_fields(v, joints)

    def observe(self, camera: Camera) -> Observation:
        """RGB from Blender plus the exact ground truth of the same view."""
        t0 = time.perf_counter()
        blender_scene.set_camera(camera)
        rgb = render.render_rgb()
        t1 = time.perf_counter()
        gt = self.ground_truth(camera)
        t2 = time.perf_counter()
        gt.rgb = rgb
        gt.timings = {"rgb": t1 - t0, "gt": t2 - t1}
        return gt


def needs_pixels(detector: str) -> bool:
    """Whether detector ``detector`` reads the RGB image (every registered or plug-in detector but
    ``simulated``, which reads the ground-truth passes)."""
    return detector != "simulated"


class RecordingSimWorld(SimWorld):
    """A :class:`SimWorld` (ray casts only, black RGB) that remembers each ``capture``: ``captures``
    is a list of (robot state, Observation), in order, for rendering their RGB afterwards."""

    def __init__(self, resolved: ResolvedScene, body_model: BodyModel):
        super().__init__(resolved, body_model)
        self.captures: list = []

    def capture(self, state) -> Observation:
        obs = super().capture(state)
        self.captures.append((state, obs))
        return obs


def render_captures(resolved: ResolvedScene, body_model: BodyModel, captures: list) -> dict:
    """Render the RGB of ``captures`` ((robot state, Observation) pairs) with ``resolved.spec.render``
    (engine, samples) and put each image in its observation's ``rgb`` (in place): the robot posed at
    the capture's state, the observation's camera. Builds the Blender scene once. Returns timings [s]:
    ``build`` (the scene) and ``render`` (all images)."""
    t0 = time.perf_counter()
    world = BlenderWorld(resolved, body_model)
    t1 = time.perf_counter()
    for state, obs in captures:
        if state is not None and world.robot is not None:
            blender_scene.pose_robot(world.robot_objects, world.robot.fk(state))
        tr = time.perf_counter()
        blender_scene.set_camera(obs.camera)
        obs.rgb = render.render_rgb()
        obs.timings = {**obs.timings, "rgb_after_loop": time.perf_counter() - tr}
    return {"build": t1 - t0, "render": time.perf_counter() - t1}
