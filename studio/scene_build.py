"""From a scene spec to the full resolved scene: the pipeline's resolution, then the parts that need
Blender (the cloth-simulated blanket), then the robot's camera IK over all of it.

Order matters: the blanket settles on the person and furniture; the robot's views are then solved
against everything, blanket included (its base must not stand in the blanket's overhang).
"""
from __future__ import annotations

from pipeline.body import skeleton
from pipeline.body.model import BodyModel
from pipeline.scene.resolve import ResolvedScene, SceneMesh, resolve_scene
from pipeline.scene.robot_views import attach_robot
from pipeline.scene.spec import SceneSpec


def blanket_mesh(resolved: ResolvedScene, model: BodyModel) -> tuple[SceneMesh, dict]:
    """Drop the scene's blanket (cached by its inputs) and return it as a static mesh with its stats."""
    from studio.blanket import cached_blanket

    spec = resolved.spec
    joints = skeleton.joints_by_name(resolved.body.joints[0])
    colliders = [
        (m.name, m.vertices, m.faces) for i, m in enumerate(resolved.meshes)
        if i != resolved.human_index and (m.kind == "furniture" or m.name == "floor")
    ]
    result = cached_blanket(spec.blanket, resolved.human_vertices, model.faces, joints, colliders, spec.seed)
    mesh = SceneMesh("blanket", result.vertices, result.faces, "blanket", tuple(spec.blanket.color), smooth=True)
    return mesh, dict(result.stats)


def build_resolved(spec: SceneSpec, model: BodyModel, source: str = "scene", simulate_blanket: bool = True) -> ResolvedScene:
    """Resolve ``spec``: body, placement, furniture, (blanket), robot states and cameras per view.

    ``simulate_blanket=False`` skips the cloth (used by ``validate``: the robot is then checked
    against the scene without the blanket). Raises ``SpecError`` for bad input."""
    resolved = resolve_scene(spec, model, source)
    if spec.blanket.enabled and simulate_blanket:
        mesh, stats = blanket_mesh(resolved, model)
        resolved.meshes.append(mesh)
        resolved.extras["blanket"] = stats
    attach_robot(resolved, source)
    return resolved
