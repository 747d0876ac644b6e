"""The Blender world: a resolved scene built in Blender, observed from any camera (imports bpy).

:class:`BlenderWorld` is a :class:`pipeline.scene.sim_world.SimWorld` (exact ray-cast ground truth, the
robot's LiDAR and touch, the ``pipeline.sensing.World`` boundary) that also renders RGB
with Cycles or Workbench; the robot's Blender objects are posed with it (its arm can enter the
camera's view).

Pixels only where a consumer reads them: :func:`needs_pixels` says whether a detector reads RGB
(all but the simulated one, which reads the ground-truth passes). An episode whose detector does
not runs on a :class:`RecordingSimWorld` (ray casts only: no Blender on the loop's critical path);
:func:`render_captures` then renders the RGB of its captures for the report's figures, after the
loop, with Blender (Workbench by default); :class:`BackgroundRenderer` renders the same images in a
child process while the loop runs (each capture is sent to it as it is made), so the renders leave
the critical path where a second core is free.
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
    is a list of (robot state, Observation), in order, for rendering their RGB afterwards.
    ``on_capture(state, observation)``, when given, is called with each (e.g.
    :meth:`BackgroundRenderer.submit`)."""

    def __init__(self, resolved: ResolvedScene, body_model: BodyModel, on_capture=None):
        super().__init__(resolved, body_model)
        self.captures: list = []
        self.on_capture = on_capture

    def capture(self, state) -> Observation:
        obs = super().capture(state)
        self.captures.append((state, obs))
        if self.on_capture is not None:
            self.on_capture(state, obs)
        return obs


def _render_one(world: BlenderWorld, state, camera: Camera) -> np.ndarray:
    if state is not None and world.robot is not None:
        blender_scene.pose_robot(world.robot_objects, world.robot.fk(state))
    blender_scene.set_camera(camera)
    return render.render_rgb()


class BackgroundRenderer:
    """The RGB of an episode's captures, rendered in a child process while the loop runs.

    ``submit(state, observation)`` with each capture as it is made (``RecordingSimWorld``'s
    ``on_capture``); ``collect(captures)`` after the loop puts every image in its observation's
    ``rgb``, exactly the images :func:`render_captures` gives (the same scene, settings and order:
    tested). If the child cannot start or fails, ``collect`` renders what is missing in this
    process with :func:`render_captures` and says so in the returned timings (``fallback``)."""

    def __init__(self, resolved: ResolvedScene | None = None, timeout_s: float = 600.0):
        import multiprocessing

        from studio.blender_process import render_server

        ctx = multiprocessing.get_context("spawn")
        self.resolved = None
        self.timeout_s = float(timeout_s)
        self._requests, self._results = ctx.Queue(), ctx.Queue()
        self._proc = ctx.Process(target=render_server, args=(self._requests, self._results), daemon=True)
        self._proc.start()
        self._sent = 0
        if resolved is not None:
            self.set_scene(resolved)

    def set_scene(self, resolved: ResolvedScene) -> None:
        """The scene to build and render (once, before the first ``submit``; the child imports
        Blender, torch and Anny meanwhile)."""
        if self.resolved is not None:
            raise RuntimeError("BackgroundRenderer: the scene is already set")
        self.resolved = resolved
        self._requests.put(resolved)

    def submit(self, state, obs: Observation) -> None:
        self._requests.put((self._sent, state, obs.camera))
        self._sent += 1

    def collect(self, captures: list, body_model: BodyModel) -> dict:
        """Wait for the child's images of ``captures`` (the list submitted, in order); returns
        timings [s]: ``waited`` (after the loop), ``render`` (the child's render time), ``fallback``
        (None, or why this process rendered instead)."""
        import queue

        if self.resolved is None:
            raise RuntimeError("BackgroundRenderer.collect: no scene was set")
        t = time.perf_counter()
        self._requests.put(None)
        got: dict[int, tuple] = {}
        fallback = None
        waited = 0.0
        while len(got) < len(captures) and fallback is None:
            try:
                i, rgb, dt = self._results.get(timeout=1.0)
            except queue.Empty:
                waited += 1.0
                if not self._proc.is_alive() and self._results.empty():
                    fallback = f"the background renderer exited (code {self._proc.exitcode})"
                elif waited >= self.timeout_s:
                    fallback = f"no image from the background renderer in {self.timeout_s:.0f} s"
                continue
            if i == "ready":
                continue
            if i == "error":
                fallback = f"the background renderer failed: {rgb.splitlines()[0]}"
                break
            got[int(i)] = (rgb, dt)
        # every image is here: the child need not tear Blender down before the report goes on
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=10.0)
        for i, (state, obs) in enumerate(captures):
            if i in got:
                obs.rgb = got[i][0]
                obs.timings = {**obs.timings, "rgb_background": got[i][1]}
        missing = [c for i, c in enumerate(captures) if i not in got]
        if missing:
            render_captures(self.resolved, body_model, missing)
        return {"waited": time.perf_counter() - t, "render": sum(dt for _, dt in got.values()), "fallback": fallback}

    def close(self) -> None:
        if self._proc.is_alive():
            self._proc.terminate()
        self._proc.join(timeout=5.0)


def render_captures(resolved: ResolvedScene, body_model: BodyModel, captures: list) -> dict:
    """Render the RGB of ``captures`` ((robot state, Observation) pairs) with ``resolved.spec.render``
    (engine, samples) and put each image in its observation's ``rgb`` (in place): the robot posed at
    the capture's state, the observation's camera. Builds the Blender scene once. Returns timings [s]:
    ``build`` (the scene) and ``render`` (all images)."""
    t0 = time.perf_counter()
    world = BlenderWorld(resolved, body_model)
    t1 = time.perf_counter()
    for state, obs in captures:
        tr = time.perf_counter()
        obs.rgb = _render_one(world, state, obs.camera)
        obs.timings = {**obs.timings, "rgb_after_loop": time.perf_counter() - tr}
    return {"build": t1 - t0, "render": time.perf_counter() - t1}
