"""BodyModel over the real Anny model: shapes, gradients, world placement, joint names."""
import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.model import PHENOTYPE_NAMES, BodyParams, stack_params
from pipeline.rotations import axis_angle_to_matrix


def _params(b: int, seed: int = 0) -> BodyParams:
    g = torch.Generator().manual_seed(seed)
    return BodyParams(
        pose=0.2 * torch.randn(b, skeleton.NUM_POSE_JOINTS, 3, generator=g),
        global_orient=0.5 * torch.randn(b, 3, generator=g),
        transl=torch.randn(b, 3, generator=g),
        phenotype=torch.rand(b, len(PHENOTYPE_NAMES), generator=g) * 0.5 + 0.25,
    )


def test_shapes(body_model):
    out = body_model(_params(2))
    V = body_model.num_vertices
    assert V == 13718
    assert out.vertices.shape == (2, V, 3)
    assert out.joints.shape == (2, len(skeleton.EVAL_JOINT_NAMES), 3)
    assert out.keypoints.shape == (2, 17, 3)
    assert out.bone_heads.shape == (2, len(body_model.bone_labels), 3)
    assert body_model.faces.shape[1] == 3 and body_model.faces.max() < V
    assert body_model.vertex_parts.shape == (V,)
    assert set(np.unique(body_model.vertex_parts)) == set(skeleton.BODY_PART_IDS.values())
    assert torch.isfinite(out.vertices).all()


def test_gradients_flow_to_every_input(body_model):
    p = _params(1)
    for t in p.tensors():
        t.requires_grad_(True)
    out = body_model(p)
    (out.vertices.square().sum() + out.joints.sum()).backward()
    for name, t in zip(("pose", "global_orient", "transl", "phenotype"), p.tensors()):
        assert t.grad is not None and torch.isfinite(t.grad).all(), name
        assert t.grad.abs().sum() > 0, name


def test_global_transform_is_rigid(body_model):
    p = _params(2, seed=1)
    local = BodyParams(p.pose, torch.zeros_like(p.global_orient), torch.zeros_like(p.transl), p.phenotype)
    with torch.no_grad():
        world, body = body_model(p), body_model(local)
    R = axis_angle_to_matrix(p.global_orient.double())
    for a, b in ((world.vertices, body.vertices), (world.joints, body.joints), (world.keypoints, body.keypoints)):
        expected = b.double() @ R.transpose(-1, -2) + p.transl.double()[:, None]
        torch.testing.assert_close(a.double(), expected, atol=1e-5, rtol=0)


def test_paper_joint_names_exist():
    for name in ("Head", "Pelvis", "R Wrist", "L Wrist", "R Ankle", "L Ankle"):
        assert name in skeleton.EVAL_JOINT_NAMES


def test_batched_forward_equals_per_item(body_model):
    p = _params(3, seed=2)
    with torch.no_grad():
        batched = body_model(p)
        single = [body_model(p.index(i)) for i in range(3)]
    for i, s in enumerate(single):
        torch.testing.assert_close(batched.vertices[i : i + 1], s.vertices, atol=1e-5, rtol=0)
        torch.testing.assert_close(batched.joints[i : i + 1], s.joints, atol=1e-5, rtol=0)
    stacked = stack_params([p.index(i) for i in range(3)])
    torch.testing.assert_close(stacked.pose, p.pose)


def test_body_frame_conventions(body_model):
    with torch.no_grad():
        out = body_model(BodyParams.neutral(1))
    j = {n: out.joints[0, k] for k, n in enumerate(skeleton.EVAL_JOINT_NAMES)}
    assert j["L Shoulder"][0] > 0 > j["R Shoulder"][0]  # left is +X
    assert j["L Wrist"][0] > 0 and j["L Ankle"][0] > 0 > j["R Ankle"][0]
    assert j["Head"][2] > j["Pelvis"][2] > j["L Ankle"][2]  # +Z up
    torch.testing.assert_close(j["Pelvis"], torch.zeros(3), atol=1e-6, rtol=0)  # origin at the root
    nose = out.keypoints[0, skeleton.COCO_KEYPOINT_NAMES.index("nose")]
    assert nose[1] < j["Head"][1]  # faces -Y


def test_the_skinning_kernel_is_built_once_and_gives_the_same_numbers(body_model):
    from anny.skinning import warp_skinning

    cached = warp_skinning.get_kernel
    assert getattr(cached, "_hmr_cached", False)  # installed when Anny is loaded
    g = torch.Generator().manual_seed(0)
    p = BodyParams(0.3 * torch.randn(2, 19, 3, generator=g), 0.5 * torch.randn(2, 3, generator=g),
                   torch.randn(2, 3, generator=g), torch.rand(2, 6, generator=g))
    ts = [t.clone().requires_grad_(True) for t in p.tensors()]

    def forward_and_grads():
        for t in ts:
            t.grad = None
        v = body_model.vertices(BodyParams(*ts))
        (v * torch.linspace(-1, 1, v.numel()).reshape(v.shape)).sum().backward()
        return [v.detach().clone()] + [t.grad.clone() for t in ts]

    before = cached.cache_info().hits
    a = forward_and_grads()
    assert cached.cache_info().hits > before  # the kernel of the first forward is reused
    warp_skinning.get_kernel = cached.__wrapped__  # Anny's own: a fresh kernel every call
    try:
        b = forward_and_grads()
    finally:
        warp_skinning.get_kernel = cached
    assert all(torch.equal(x, y) for x, y in zip(a, b))
