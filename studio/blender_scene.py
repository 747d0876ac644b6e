"""Build the Blender scene of a :class:`pipeline.scene.resolve.ResolvedScene` (imports bpy).

Every object is made from the resolved triangles, so what Cycles renders is exactly what the
ground-truth ray caster sees.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from pipeline.body.appearance import REGIONS
from pipeline.camera import Camera
from pipeline.scene.resolve import ResolvedScene
from pipeline.scene.spec import SceneSpec

# OpenCV camera axes (x right, y down, z forward) to Blender's (x right, y up, looking along -z)
_CV_TO_BLENDER = np.diag([1.0, -1.0, -1.0, 1.0])


def reset() -> None:
    """An empty scene with metric units."""
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.unit_settings.system = "METRIC"
    scene.unit_settings.scale_length = 1.0


def _material(name: str, color, roughness: float = 0.6, specular: float = 0.3) -> bpy.types.Material:
    mat = bpy.data.materials.new(name)
    rgba = (float(color[0]), float(color[1]), float(color[2]), 1.0)
    mat.diffuse_color = rgba  # Workbench
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = rgba
    bsdf.inputs["Roughness"].default_value = roughness
    bsdf.inputs["Specular IOR Level"].default_value = specular
    return mat


def _edge_material(name: str, below, above, field: str, roughness: float) -> bpy.types.Material:
    """Colour ``below`` where the interpolated vertex attribute ``field`` is < 0, else ``above``."""
    mat = _material(name, below, roughness)
    nodes, links = mat.node_tree.nodes, mat.node_tree.links
    attr = nodes.new("ShaderNodeAttribute")
    attr.attribute_type = "GEOMETRY"
    attr.attribute_name = field
    step = nodes.new("ShaderNodeMath")
    step.operation = "GREATER_THAN"
    step.inputs[1].default_value = 0.0
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.inputs["A"].default_value = (*below, 1.0)
    mix.inputs["B"].default_value = (*above, 1.0)
    links.new(attr.outputs["Fac"], step.inputs[0])
    links.new(step.outputs["Value"], mix.inputs["Factor"])
    links.new(mix.outputs["Result"], mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"])
    return mat


def add_mesh(name: str, vertices: np.ndarray, faces: np.ndarray, materials: list, face_material=None, smooth=False):
    """A mesh object in the world frame (identity transform: vertices are world coordinates)."""
    mesh = bpy.data.meshes.new(name)
    n_v, n_f = len(vertices), len(faces)
    mesh.vertices.add(n_v)
    mesh.vertices.foreach_set("co", np.asarray(vertices, dtype=np.float32).ravel())
    mesh.loops.add(3 * n_f)
    mesh.loops.foreach_set("vertex_index", np.asarray(faces, dtype=np.int32).ravel())
    mesh.polygons.add(n_f)
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * n_f, 3, dtype=np.int32))
    mesh.polygons.foreach_set("loop_total", np.full(n_f, 3, dtype=np.int32))
    for m in materials:
        mesh.materials.append(m)
    if face_material is not None:
        mesh.polygons.foreach_set("material_index", np.asarray(face_material, dtype=np.int32))
    mesh.polygons.foreach_set("use_smooth", np.full(n_f, smooth, dtype=bool))
    mesh.update()
    mesh.validate(verbose=False)
    obj = bpy.data.objects.new(name, mesh)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def _add_lights(spec: SceneSpec, center: np.ndarray) -> None:
    L = spec.lights
    sun = bpy.data.lights.new("sun", type="SUN")
    sun.energy = L.sun_strength
    sun.angle = math.radians(5.0)
    sun_obj = bpy.data.objects.new("sun", sun)
    el, az = math.radians(L.sun_elevation_deg), math.radians(L.sun_azimuth_deg)
    # Blender lights shine along their local -Z: tilt from the zenith by (90 - elevation)
    sun_obj.rotation_euler = (math.pi / 2 - el, 0.0, az)
    bpy.context.scene.collection.objects.link(sun_obj)

    area = bpy.data.lights.new("ceiling", type="AREA")
    area.energy = L.ceiling_power
    area.size = 1.6
    area_obj = bpy.data.objects.new("ceiling", area)
    area_obj.location = (float(center[0]), float(center[1]), spec.room.wall_height - 0.05)
    bpy.context.scene.collection.objects.link(area_obj)

    world = bpy.data.worlds.new("world")
    bg = world.node_tree.nodes["Background"]
    bg.inputs["Color"].default_value = (0.8, 0.8, 0.8, 1.0)
    bg.inputs["Strength"].default_value = L.world_strength
    bpy.context.scene.world = world


def build_scene(resolved: ResolvedScene, face_regions: np.ndarray, fields: dict[str, np.ndarray]) -> dict[str, bpy.types.Object]:
    """Create every object of the scene; returns name -> object.

    face_regions (F,) ids into ``appearance.REGIONS``; fields: per-vertex clothing-edge fields.
    """
    reset()
    spec = resolved.spec
    app = spec.human.appearance
    colors = {"skin": app.skin, "top": app.top, "bottom": app.bottom, "shoes": app.shoes, "hair": app.hair}
    rough = {"skin": 0.5, "top": 0.85, "bottom": 0.8, "shoes": 0.4, "hair": 0.7}
    edges = {"waist": ("bottom", "top"), "sleeve": ("top", "skin")}
    human_mats = [
        _edge_material(f"human_{r}", colors[edges[r][0]], colors[edges[r][1]], f"hmr_{r}", rough[edges[r][0]])
        if r in edges else _material(f"human_{r}", colors[r], rough[r])
        for r in REGIONS
    ]
    objects = {}
    shared: dict[tuple, bpy.types.Material] = {}
    for i, m in enumerate(resolved.meshes):
        if i == resolved.human_index:
            obj = add_mesh(m.name, m.vertices, m.faces, human_mats, face_regions, smooth=True)
            for key, values in fields.items():
                attr = obj.data.attributes.new(f"hmr_{key}", "FLOAT", "POINT")
                attr.data.foreach_set("value", np.asarray(values, dtype=np.float32))
            objects[m.name] = obj
            continue
        key = tuple(m.color)
        if key not in shared:
            shared[key] = _material(f"mat_{len(shared)}", m.color, 0.7)
        objects[m.name] = add_mesh(m.name, m.vertices, m.faces, [shared[key]], smooth=m.smooth)
    _add_lights(spec, resolved.placement.translation)
    return objects


def set_camera(camera: Camera, name: str = "camera") -> bpy.types.Object:
    """Make ``camera`` the scene camera (pinhole with square pixels; principal point via shift)."""
    intr = camera.intrinsics
    if abs(intr.fx - intr.fy) > 1e-6 * intr.fx:
        raise ValueError(f"camera: fx {intr.fx} != fy {intr.fy}; Blender needs square pixels")
    scene = bpy.context.scene
    cam_data = bpy.data.cameras.get(name) or bpy.data.cameras.new(name)
    cam_data.sensor_fit = "HORIZONTAL"
    cam_data.sensor_width = 36.0
    cam_data.lens = intr.fx * 36.0 / intr.width
    big = max(intr.width, intr.height)
    cam_data.shift_x = (intr.width / 2 - 0.5 - intr.cx) / big
    cam_data.shift_y = (intr.cy + 0.5 - intr.height / 2) / big
    cam_data.clip_start = 0.01
    cam_data.clip_end = 100.0
    obj = bpy.data.objects.get(name)
    if obj is None:
        obj = bpy.data.objects.new(name, cam_data)
        scene.collection.objects.link(obj)
    from mathutils import Matrix

    obj.matrix_world = Matrix((camera.world_from_camera @ _CV_TO_BLENDER).tolist())
    scene.camera = obj
    scene.render.resolution_x = intr.width
    scene.render.resolution_y = intr.height
    scene.render.resolution_percentage = 100
    scene.render.pixel_aspect_x = 1.0
    scene.render.pixel_aspect_y = 1.0
    return obj



def add_robot(link_meshes: dict[str, list[tuple[np.ndarray, np.ndarray, tuple]]]) -> dict[str, bpy.types.Object]:
    """One object per robot link, its vertices in the link frame (pose it with :func:`pose_robot`).

    link_meshes: link -> list of (vertices (N, 3) in the link frame, faces (M, 3), colour)."""
    objects = {}
    mats: dict[tuple, bpy.types.Material] = {}
    for link, pieces in link_meshes.items():
        verts, faces, mat_index, colors = [], [], [], []
        offset = 0
        for v, f, color in pieces:
            key = tuple(color)
            if key not in mats:
                mats[key] = _material(f"robot_{len(mats)}", color, roughness=0.35, specular=0.5)
            if key not in colors:
                colors.append(key)
            verts.append(v)
            faces.append(f + offset)
            mat_index.append(np.full(len(f), colors.index(key)))
            offset += len(v)
        obj = add_mesh(f"robot/{link}", np.concatenate(verts), np.concatenate(faces), [mats[c] for c in colors],
                       np.concatenate(mat_index))
        objects[link] = obj
    return objects


def pose_robot(objects: dict[str, bpy.types.Object], world_from_link: dict[str, np.ndarray]) -> None:
    """Set each link object's world matrix (the rigid-link transforms of the forward kinematics)."""
    from mathutils import Matrix

    for link, obj in objects.items():
        obj.matrix_world = Matrix(np.asarray(world_from_link[link], dtype=np.float64).tolist())
