"""The Blender world: a resolved scene built in Blender, observed from any camera (imports bpy).

Implements :class:`pipeline.observation.World`: RGB from Cycles/Workbench, exact ground truth
from Embree ray casts over the same triangles.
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
from studio import blender_scene, render


class BlenderWorld:
    """Build once, then ``observe(camera)`` as often as needed (the scene stays loaded)."""

    def __init__(self, resolved: ResolvedScene, body_model: BodyModel):
        self.resolved = resolved
        self.body_model = body_model
        regions, fields = self._regions(resolved, body_model)
        self.objects = blender_scene.build_scene(resolved, regions, fields)
        render.configure(resolved.spec.render, resolved.spec.seed)
        self.caster = RayCaster([(m.vertices, m.faces) for m in resolved.meshes])
        self.instance_ids = [m.instance_id for m in resolved.meshes]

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
