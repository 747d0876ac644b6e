"""Render the pose library (or ad-hoc poses) so that a person can check them by eye.

    python scripts/preview_poses.py --out /tmp/pose_previews                 # whole library + contact sheet
    python scripts/preview_poses.py --group sitting --views front,side
    python scripts/preview_poses.py --pose standing/waving --pose sitting/upright
    python scripts/preview_poses.py --angles "shoulder.L=0,-60,0;elbow.L=0,0,90"   # ad-hoc, degrees
    python scripts/preview_poses.py --samples sitting:6 --seed 3             # random poses (samplers)

Self-contained Blender scene (bpy, Workbench engine by default, Cycles with --engine cycles): the
body mesh from ``BodyModel`` vertices + faces, coloured by body part (left limbs warm, right limbs
cool), a floor, a sun light and a camera. Standing and sitting poses stand on the floor (a simple
seat block is drawn under sitting poses: seat top at the lowest point of the buttocks); lying poses
are rotated onto their back on a mattress block. Views: ``front`` (front-left, ~3 m), ``side``
(from the person's left), ``back`` (back-right), ``top``. One PNG per pose and view, plus
``contact_sheet.png`` with every pose as a row.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import pathlib
import sys

import numpy as np
import torch

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from pipeline.body import skeleton  # noqa: E402
from pipeline.body.model import BodyModel, BodyParams  # noqa: E402

# part name -> RGB, left side warm (red/orange), right side cool (blue/green)
PART_COLORS: dict[str, tuple[float, float, float]] = {
    "head": (0.85, 0.75, 0.65), "neck": (0.8, 0.7, 0.6), "torso": (0.7, 0.7, 0.7), "pelvis": (0.5, 0.5, 0.5),
    "upper_arm.L": (0.9, 0.2, 0.15), "forearm.L": (0.95, 0.5, 0.1), "hand.L": (1.0, 0.85, 0.2),
    "upper_arm.R": (0.15, 0.3, 0.9), "forearm.R": (0.1, 0.65, 0.9), "hand.R": (0.3, 0.9, 0.9),
    "thigh.L": (0.75, 0.1, 0.35), "shin.L": (0.95, 0.4, 0.6), "foot.L": (1.0, 0.7, 0.8),
    "thigh.R": (0.1, 0.45, 0.2), "shin.R": (0.3, 0.75, 0.35), "foot.R": (0.6, 0.95, 0.5),
}

VIEWS = ("front", "side", "back", "top")


@dataclasses.dataclass
class PreviewItem:
    name: str  # file-name friendly label, e.g. "standing/neutral"
    angles: torch.Tensor  # (19, 3) [rad]
    support: str = "floor"  # floor | seat | mattress
    description: str = ""


def parse_angles(spec: str) -> torch.Tensor:
    """``"shoulder.L=0,-60,0;elbow.L=0,0,90"`` (degrees) -> (19, 3) radians."""
    angles = torch.zeros(skeleton.NUM_POSE_JOINTS, 3)
    for part in filter(None, (p.strip() for p in spec.split(";"))):
        name, _, vals = part.partition("=")
        name = name.strip()
        if name not in skeleton.POSE_JOINT_NAMES:
            raise SystemExit(f"unknown joint {name!r}; known: {', '.join(skeleton.POSE_JOINT_NAMES)}")
        xyz = [float(v) for v in vals.split(",")]
        if len(xyz) != 3:
            raise SystemExit(f"{name}: need 3 angles x,y,z, got {vals!r}")
        angles[skeleton.POSE_JOINT_NAMES.index(name)] = torch.tensor(xyz).deg2rad()
    return angles


def _box(bpy, name, lo, hi, color):
    (x0, y0, z0), (x1, y1, z1) = lo, hi
    verts = [(x, y, z) for x in (x0, x1) for y in (y0, y1) for z in (z0, z1)]
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    attr = me.color_attributes.new("Col", "FLOAT_COLOR", "CORNER")
    for d in attr.data:
        d.color = (*color, 1.0)
    ob = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def _look_at(obj, target):
    from mathutils import Vector

    direction = Vector(target) - obj.location
    obj.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()


class Renderer:
    def __init__(self, resolution: int = 480, engine: str = "workbench"):
        import bpy

        self.bpy = bpy
        self.resolution = resolution
        self.engine = engine
        self.model = BodyModel()
        face_part = self.model.face_parts
        palette = np.array([(0.5, 0.5, 0.5)] + [PART_COLORS[p] for p in skeleton.BODY_PART_NAMES])
        self.face_colors = palette[face_part]  # (F, 3)

    def _reset_scene(self):
        bpy = self.bpy
        bpy.ops.wm.read_factory_settings(use_empty=True)
        sc = bpy.context.scene
        sc.render.resolution_x = self.resolution
        sc.render.resolution_y = self.resolution
        sc.render.image_settings.file_format = "PNG"
        if self.engine == "cycles":
            sc.render.engine = "CYCLES"
            sc.cycles.samples = 16
            sc.cycles.device = "CPU"
        else:
            sc.render.engine = "BLENDER_WORKBENCH"
            sh = sc.display.shading
            sh.light = "STUDIO"
            sh.color_type = "VERTEX"
            sh.show_shadows = False
            sh.show_cavity = False
            sh.show_object_outline = True
        world = bpy.data.worlds.new("world")
        world.color = (0.9, 0.9, 0.92)
        sc.world = world
        sun = bpy.data.lights.new("sun", "SUN")
        sun.energy = 3.0
        sun_ob = bpy.data.objects.new("sun", sun)
        sun_ob.rotation_euler = (math.radians(40), math.radians(10), math.radians(30))
        sc.collection.objects.link(sun_ob)
        cam = bpy.data.cameras.new("camera")
        cam.lens = 50
        cam.clip_end = 100
        cam_ob = bpy.data.objects.new("camera", cam)
        sc.collection.objects.link(cam_ob)
        sc.camera = cam_ob
        return sc, cam_ob

    def _body_mesh(self, verts: np.ndarray):
        bpy = self.bpy
        me = bpy.data.meshes.new("body")
        me.from_pydata(verts.tolist(), [], self.model.faces.tolist())
        attr = me.color_attributes.new("Col", "FLOAT_COLOR", "CORNER")
        corner_colors = np.repeat(self.face_colors, 3, axis=0)
        rgba = np.concatenate([corner_colors, np.ones((len(corner_colors), 1))], 1).astype(np.float32)
        attr.data.foreach_set("color", rgba.ravel())
        for p in me.polygons:
            p.use_smooth = True
        ob = bpy.data.objects.new("body", me)
        bpy.context.scene.collection.objects.link(ob)
        mat = bpy.data.materials.new("skin")
        mat.diffuse_color = (0.8, 0.7, 0.6, 1.0)
        me.materials.append(mat)
        return ob

    def place(self, item: PreviewItem, verts: np.ndarray, bone_heads: np.ndarray) -> tuple[np.ndarray, list]:
        """Body vertices in the preview's world, plus props (boxes) as (name, lo, hi, colour)."""
        parts = self.model.vertex_parts
        pid = skeleton.BODY_PART_IDS
        props = []
        if item.support == "mattress":
            # lying on the back: rotate -90 deg about X (face -Y -> +Z up, head -> +Y)
            rot = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], dtype=np.float64)
            v = verts @ rot.T
            top = 0.5
            # rest on the lowest points of the back / pelvis (not on a raised knee or arm)
            torso = np.isin(parts, [pid["torso"], pid["pelvis"]])
            v[:, 2] += top - v[torso, 2].min()
            lo, hi = v.min(0), v.max(0)
            props.append(("mattress", (lo[0] - 0.3, lo[1] - 0.2, 0.0), (hi[0] + 0.3, hi[1] + 0.2, top), (0.55, 0.6, 0.75)))
            return v, props
        v = verts.copy()
        v[:, 2] -= v[:, 2].min()
        if item.support == "seat":
            pelvis = parts == pid["pelvis"]
            seat_top = v[pelvis, 2].min()
            bl = self.model.bone_labels
            knee_y = max(bone_heads[bl.index("lowerleg01.L"), 1], bone_heads[bl.index("lowerleg01.R"), 1])
            back_y = v[pelvis, 1].max() + 0.02
            props.append(("seat", (-0.25, knee_y + 0.06, 0.0), (0.25, back_y, seat_top), (0.55, 0.4, 0.3)))
            props.append(("backrest", (-0.25, back_y, seat_top), (0.25, back_y + 0.04, seat_top + 0.5), (0.55, 0.4, 0.3)))
        return v, props

    def render(self, items: list[PreviewItem], out_dir: pathlib.Path, views=("front",), phenotype=None) -> list[list[pathlib.Path]]:
        out_dir.mkdir(parents=True, exist_ok=True)
        n = len(items)
        params = BodyParams.neutral(n)
        params.pose = torch.stack([it.angles.float() for it in items])
        if phenotype is not None:
            params.phenotype = torch.as_tensor(phenotype, dtype=torch.float32).expand(n, 6).clone()
        with torch.no_grad():
            out = self.model(params)
        all_paths = []
        for i, item in enumerate(items):
            verts, props = self.place(item, out.vertices[i].double().numpy(), out.bone_heads[i].double().numpy())
            paths = []
            for view in views:
                sc, cam = self._reset_scene()
                self._body_mesh(verts)
                _box(self.bpy, "floor", (-3, -3, -0.01), (3, 3, 0.0), (0.8, 0.8, 0.78))
                for name, lo, hi, col in props:
                    _box(self.bpy, name, lo, hi, col)
                lo, hi = verts.min(0), verts.max(0)
                center = (lo + hi) / 2
                extent = float(np.max(hi - lo))
                # 50 mm lens on a 36 mm sensor sees 0.72 m across per metre of distance
                dist = max(2.4, extent * 1.2 / 0.72)
                if view == "front":
                    d = np.array([0.55, -0.8, 0.12])
                elif view == "side":
                    d = np.array([1.0, 0.0, 0.08])
                elif view == "back":
                    d = np.array([-0.55, 0.8, 0.15])
                elif view == "top":
                    d = np.array([0.3, -0.35, 1.0])
                else:
                    raise SystemExit(f"unknown view {view!r}; known: {', '.join(VIEWS)}")
                d = d / np.linalg.norm(d)
                cam.location = tuple(center + d * dist)
                _look_at(cam, tuple(center))
                path = out_dir / f"{item.name.replace('/', '__')}__{view}.png"
                sc.render.filepath = str(path)
                self.bpy.ops.render.render(write_still=True)
                paths.append(path)
            all_paths.append(paths)
        return all_paths


def contact_sheet(items: list[PreviewItem], paths: list[list[pathlib.Path]], out: pathlib.Path, cols: int = 4) -> pathlib.Path:
    """Grid of (pose, views) tiles with the pose name written above each tile."""
    from PIL import Image, ImageDraw

    tiles = []
    for item, ps in zip(items, paths):
        ims = [Image.open(p).convert("RGB") for p in ps]
        w, h = ims[0].size
        tile = Image.new("RGB", (w * len(ims), h + 22), "white")
        for k, im in enumerate(ims):
            tile.paste(im, (k * w, 22))
        ImageDraw.Draw(tile).text((6, 4), item.name, fill="black")
        tiles.append(tile)
    tw, th = tiles[0].size
    cols = max(1, min(cols, len(tiles)))
    rows = math.ceil(len(tiles) / cols)
    sheet = Image.new("RGB", (tw * cols, th * rows), "white")
    for k, t in enumerate(tiles):
        sheet.paste(t, ((k % cols) * tw, (k // cols) * th))
    sheet.save(out)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("/tmp/pose_previews"))
    ap.add_argument("--group", choices=["standing", "sitting", "lying"], help="only this group of the library")
    ap.add_argument("--pose", action="append", default=[], help="only this library pose (group/name); repeatable")
    ap.add_argument("--angles", action="append", default=[], help='ad-hoc pose "joint=x,y,z;..." in degrees; repeatable')
    ap.add_argument("--support", default="floor", choices=["floor", "seat", "mattress"], help="support for --angles poses")
    ap.add_argument("--samples", help="random poses from pipeline.body.samplers: GROUP:N (GROUP may be 'any')")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--views", default=None, help=f"comma-separated of {', '.join(VIEWS)} (default front,side)")
    ap.add_argument("--resolution", type=int, default=400)
    ap.add_argument("--engine", choices=["workbench", "cycles"], default="workbench")
    ap.add_argument("--cols", type=int, default=3, help="contact sheet columns")
    ap.add_argument("--phenotype", help="6 comma-separated phenotype values (gender,age,muscle,weight,height,proportions)")
    args = ap.parse_args(argv)

    items: list[PreviewItem] = []
    if args.angles:
        for k, spec in enumerate(args.angles):
            items.append(PreviewItem(f"adhoc_{k}", parse_angles(spec), args.support, spec))
    elif args.samples:
        from pipeline.body.pose_library import SUPPORT_OF_GROUP
        from pipeline.body.samplers import sample_pose

        group, _, count = args.samples.partition(":")
        group_arg = None if group == "any" else group
        poses = sample_pose(torch.Generator().manual_seed(args.seed), group_arg, int(count or 4))
        support = SUPPORT_OF_GROUP.get(group, "floor")
        items = [PreviewItem(f"sample_{group}_{k}", p, support) for k, p in enumerate(poses)]
    else:
        from pipeline.body.pose_library import load_pose_library

        lib = load_pose_library()
        keys = args.pose or [k for k in lib if args.group is None or lib[k].group == args.group]
        for key in keys:
            if key not in lib:
                raise SystemExit(f"unknown pose {key!r}; known: {', '.join(lib)}")
            e = lib[key]
            items.append(PreviewItem(key, e.angles, e.support, e.description))
    views = tuple((args.views or "front,side").split(","))
    phen = [float(v) for v in args.phenotype.split(",")] if args.phenotype else None
    renderer = Renderer(args.resolution, args.engine)
    paths = renderer.render(items, args.out, views, phen)
    sheet = contact_sheet(items, paths, args.out / "contact_sheet.png", args.cols)
    print(f"wrote {sum(map(len, paths))} images and {sheet}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
