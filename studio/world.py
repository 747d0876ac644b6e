"""The Blender world: a resolved scene built in Blender, observed from any camera (imports bpy).

Implements :class:`pipeline.observation.World`: RGB from Cycles/Workbench, exact ground truth
from Embree ray casts over the same triangles; with a robot, it is posed per state (its arm can
enter the camera's view), its LiDAR scans and its palm touches (``studio.sensors``).
"""
from __future__ import annotations

import time

import numpy as np
import torch

from pipeline import ground_truth as gtm
from pipeline import skeleton
from pipeline.appearance import clothing_fields, face_regions
from pipeline.body_model import BodyModel, BodyParams
from pipeline.camera import Camera
from pipeline.observation import Observation
from pipeline.raycast import RayCaster
from pipeline.scene_resolve import ResolvedScene
from pipeline.scene_robot import SceneGeometry, robot_scene_meshes, scene_with_robot
from studio import blender_scene, render


class BlenderWorld:
    """Build once, then ``observe(camera)`` as often as needed (the scene stays loaded)."""

    def __init__(self, resolved: ResolvedScene, body_model: BodyModel):
        self.resolved = resolved
        self.body_model = body_model
        regions, fields = self._regions(resolved, body_model)
        self.objects = blender_scene.build_scene(resolved, regions, fields)
        render.configure(resolved.spec.render, resolved.spec.seed)
        self.robot = resolved.robot
        self.robot_state = None
        self.robot_objects: dict = {}
        if self.robot is not None:
            self.robot_objects = blender_scene.add_robot(self._robot_link_meshes())
            first = resolved.spec.views[0].name
            self.set_robot_state(resolved.robot_states[first])
        else:
            self.geometry = scene_with_robot(resolved, None)

    # the static scene's caster is the first len(resolved.meshes) meshes of self.geometry
    @property
    def caster(self) -> RayCaster:
        return self.geometry.caster

    @property
    def instance_ids(self) -> list[int]:
        return self.geometry.instance_ids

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
        self.robot_state = state
        blender_scene.pose_robot(self.robot_objects, self.robot.fk(state))
        self.geometry = scene_with_robot(self.resolved, state)

    # --- pipeline.robot_world.RobotWorld ------------------------------------------------------
    def plan_view(self, eye: np.ndarray, target: np.ndarray):
        """Camera IK for a viewpoint against the static scene (the robot's map and the person it
        sees); the arm poses of the description are tried as for scene views."""
        from pipeline.camera import Intrinsics
        from pipeline.robot.ik import camera_ik
        from pipeline.scene_robot import MAX_ARM_VIEW_FRACTION, obstacles_for, robot_view_fraction

        if self._obstacles is None:
            self._obstacles = obstacles_for(self.resolved)
        spec = self.resolved.spec
        intr = Intrinsics.from_hfov(spec.camera.image_size[0], spec.camera.image_size[1], spec.camera.hfov_rad)
        stow = dict(self.robot.stow_state().joints)
        best, best_frac, res = None, np.inf, None
        for arm in [stow] + [{**stow, **a} for a in self.robot.config.camera_arm_poses]:
            res = camera_ik(self.robot, np.asarray(eye, float), np.asarray(target, float), obstacles=self._obstacles, arm=arm)
            if not res.success:
                continue
            frac = robot_view_fraction(self.resolved, self.robot, res.state, intr)
            if frac < best_frac:
                best, best_frac = res, frac
            if frac <= MAX_ARM_VIEW_FRACTION:
                break
        return best or res

    def capture(self, state) -> Observation:
        """Move the robot to ``state`` and take an image with its head camera (RGB + ground truth)."""
        from pipeline.camera import Intrinsics

        spec = self.resolved.spec
        intr = Intrinsics.from_hfov(spec.camera.image_size[0], spec.camera.image_size[1], spec.camera.hfov_rad)
        self.set_robot_state(state)
        return self.observe(self.robot.camera(state, intr))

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
        from studio.sensors import simulate_scan

        state = state or self.robot_state
        geo = scene_with_robot(self.resolved, state, exclude_links=("base_link",))
        return simulate_scan(geo.caster, geo.instance_ids, self.robot.world_from_lidar(state), self.resolved.spec.lidar, rng)

    def touch(self, point: np.ndarray, approach: np.ndarray, rng: np.random.Generator, state=None, free_joints=None):
        """Drive the palm to ``point`` along ``approach`` (unit, into the surface) from ``state``.

        The touch IK may move only ``free_joints`` (default: the arm; the base stays where the camera
        step put it). Returns (TouchContact, IKResult); the robot is left posed at the touch."""
        from pipeline.measurements import TouchContact
        from pipeline.robot.ik import touch_ik
        from pipeline.scene_robot import obstacles_for
        from studio.sensors import simulate_touch

        state = state or self.robot_state
        spec = self.resolved.spec.touch
        approach = np.asarray(approach, dtype=np.float64)
        approach = approach / np.linalg.norm(approach)
        if self._obstacles is None:
            self._obstacles = obstacles_for(self.resolved)
        kwargs = {} if free_joints is None else {"free_joints": tuple(free_joints)}
        ik = touch_ik(self.robot, np.asarray(point, dtype=np.float64), approach, standoff_m=spec.standoff_m,
                      obstacles=self._obstacles, start=state, **kwargs)
        if not ik.success:
            nan = np.full(3, np.nan)
            return TouchContact(False, f"IK: {ik.reason}", nan, nan, approach, 0.0), ik
        self.set_robot_state(ik.state)
        palm = self.robot.world_from_palm(ik.state)[:3, 3]
        # the palm moves along its own approach axis (within the IK's approach cone of the request)
        axis = self.robot.palm_approach(ik.state)
        geo = scene_with_robot(self.resolved, ik.state, exclude_links=self.robot.hand_links)
        return simulate_touch(geo.caster, geo.instance_ids, palm, axis, spec, rng), ik

    @staticmethod
    def _regions(resolved: ResolvedScene, model: BodyModel) -> tuple[np.ndarray, dict]:
        """Clothing regions from the rest-pose body of this phenotype (they follow the pose)."""
        rest = BodyParams.neutral(1)
        rest.phenotype = resolved.params.phenotype
        with torch.no_grad():
            out = model(rest)
        v = out.vertices[0].double().numpy()
        joints = {n: out.joints[0, i].double().numpy() for i, n in enumerate(skeleton.EVAL_JOINT_NAMES)}
        return face_regions(v, model.faces, model.face_parts, joints), clothing_fields(v, joints)

    _obstacles = None

    def observe(self, camera: Camera) -> Observation:
        t0 = time.perf_counter()
        blender_scene.set_camera(camera)
        rgb = render.render_rgb()
        t1 = time.perf_counter()
        gt = self.ground_truth(camera)
        t2 = time.perf_counter()
        gt.rgb = rgb
        gt.timings = {"rgb": t1 - t0, "gt": t2 - t1}
        return gt

    def ground_truth(self, camera: Camera) -> Observation:
        """Exact passes, vertex visibility and joint/keypoint flags (no rendering)."""
        r = self.resolved
        human = r.human_index
        images = gtm.render_passes(camera, self.caster, self.instance_ids, human, self.body_model.face_parts)
        verts = r.human_vertices
        vis = gtm.vertex_visibility(camera, self.caster, verts)
        joints = gtm.point_flags(camera, self.caster, r.body.joints[0].double().numpy(), human, verts)
        kps = gtm.point_flags(camera, self.caster, r.body.keypoints[0].double().numpy(), human, verts)
        h, w = images.depth.shape
        return Observation(
            rgb=np.zeros((h, w, 3), np.uint8), camera=camera, gt=images,
            vertex_visibility=vis, joints=joints, keypoints=kps,
        )
