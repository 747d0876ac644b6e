"""Sensor fusion of sparse body-surface measurements into a pose distribution (paper Sec. "Sensor
Fusion", eq. 11-14), and the closest-sample (CS) baseline.

    t_offset = E_{(theta, beta) ~ p(.|I)} [ 1/K sum_k (w_k - m_k) ],  w_k = argmin_v |v - m_k|     (11-12)
    theta*   = argmin_theta L                                                                      (13)
    L        = -log p(theta, beta | I) + data(theta)                                               (14)

Design (docs/estimator.md, "Sensor fusion", has the reasoning and the measured numbers). The
switches named below (``data_term``, ``prior``, ``free_offset``, ...) are the fields of
:class:`FusionConfig`, passed to :func:`fuse` as one settings object:

* **Global offset** (:func:`global_offset`, picked by ``FusionConfig.offset``): ``method="paper"`` is eq. 11-12 literally (one step,
  nearest vertices); ``method="icp"`` iterates it to its fixed point (translation-only
  point-to-plane ICP with a Gaussian prior on the offset), which recovers a rigidly translated body
  to ~1 mm. :func:`fuse` uses the paper's single step on the ML mesh by default: when the *pose* is
  wrong (the usual case) the iterated fit explains pose error by translation and slides along the
  legs (measured: +4 cm in z, ML error 21 -> 35 mm instead of 26 -> 21 mm). The samples are then
  shifted by ``-t_offset`` so they meet the measurements.
* **Local optimisation** (:func:`fuse`): every sample (and the image's ML pose, as one extra
  candidate) is optimised in one batched torch graph. The data term uses the distance from each
  measurement to the sample's down-sampled surface (``pipeline.body.surface``).
  ``data_term="gaussian"`` (default) is the measurement log-likelihood of isotropic Gaussian
  noise, ``sum_k d_k^2 / (2 sigma_k^2)`` with ``sigma_k = max(measurements.sigma_m, sigma_floor_m)``:
  on the same scale as our density (``-log p`` of a Gaussian is ``1/2 |whitened residual|^2``), so
  a 2 cm-noise point moves the pose as far as the Bayes rule says. ``data_term="paper"`` is the
  literal ``alpha / K sum_k d_k`` (alpha = 0.01 was tuned against ProHMR's log-density; with our
  density it barely moves anything, kept for comparison).
* **Which density term**: ``prior="sample"`` (default) anchors each sample at itself,
  ``1/2 (x - x_s)^T P (x - x_s)``, with its measurements perturbed by its own noise draw
  (randomise-then-optimise / randomised maximum likelihood: for a linear-Gaussian model the
  optimised samples are exact posterior samples, so unmeasured parts keep their spread and
  sigma_mesh stays meaningful for the next active measurement). ``prior="density"`` is the paper's
  ``-log p(theta, beta | I)`` for every sample (all samples drift towards one mode). The ML
  candidate always uses ``-log p`` and the unperturbed measurements: it is the MAP estimate.
  By default the density sees the shifted translation (``free_offset=False``): the offset is a
  starting point, and a wrong one is pulled back by the image's translation uncertainty (our
  density, unlike ProHMR's, has the translation, and its covariance is the depth ambiguity);
  ``free_offset=True`` is the paper's behaviour (the offset is not charged).
* **Parameters**: pose, global orientation and translation (63 numbers) by default; the phenotype
  is held at each sample's value (``optimise_phenotype=True`` optimises all 69). Reason: sparse
  points barely identify 6 shape numbers (their spread is already covered by the samples and the
  offset absorbs the size/depth ambiguity), and a phenotype step re-evaluates Anny's 136 blend
  shapes and rest frames each iteration, several times the whole budget below.
* **Wide posteriors** (a distribution with a latent space: the flow's where nobody is detected):
  before the local optimisation each candidate is aligned to the points by yaw + translation from
  four yaw starts (``pipeline.estimation.registration``; kept where it lowers the candidate's
  objective, the move charged to its latent prior), and after it the best ``latent_polish``
  candidates are optimised further on their own (``FusionConfig.latent_align``, ``latent_polish``):
  the shared L-BFGS alone left them 8-55 cm from the points and chose bodies turned head to foot.
* **Speed**: the posed coarse surface is computed by a reduced, exact re-implementation of Anny's
  forward for the kept vertices only: the rest state (blend shapes, rest frames, identity-pose
  transforms) once per call without gradient, then per step 19 joint rotations about their
  reference-pose heads and a 20-bone linear blend skinning of the ~2,000 kept vertices (bones that
  are not posed move with their nearest posed ancestor, so their weights merge). The optimiser is
  L-BFGS (strong Wolfe, lr 1) on whitened coordinates ``z = L^T (x - x_0)`` (``P = L L^T``), where
  the density term is ``1/2 |z|^2`` and the problem is well conditioned.

Measurements are world points (``SurfacePoints``); nothing here imports Blender.

Devices (``pipeline.body.device``): :func:`fuse` and :func:`closest_sample` take CPU inputs and
return CPU results (``FusionResult``'s diagnostics included), computing on ``model.device``
(``BodyModel.on``); the measurement-noise draws come from CPU generators, so a seed draws the same
numbers on every device. :func:`global_offset` computes on its vertices' device.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import torch

from pipeline.body import skeleton
from pipeline.body.device import default_device, to_cpu, to_device
from pipeline.body.model import BodyModel, BodyParams
from pipeline.sensing.measurements import FreeSpaceCapsule, SurfacePoints
from pipeline.estimation.distribution import (PARAM_DIM, SLICES, PoseDistribution, PoseDistributionBase,
                                              params_to_vector, vector_to_params)
from pipeline.rotations import axis_angle_to_matrix, euler_xyz_to_matrix
from pipeline.body.surface import DownsampledSurface, downsampled_surface, nearest_vertex, point_to_surface

_OPT_DIM = SLICES["phenotype"].start  # 63: pose, global_orient, transl


# ----------------------------------------------------------------------------------------------
# the posed coarse surface, fast


class SurfaceForward:
    """Posed kept vertices of the down-sampled surface, exactly as ``BodyModel`` would give them
    (``model(params).vertices[:, surface.vertex_index]``), at a fraction of the cost.

    ``rest_state(phenotype)`` -> per-sample constants (differentiable w.r.t. the phenotype);
    ``vertices(state, pose, global_orient, transl)`` -> (S, n, 3) world vertices (float32 by default).
    Exact to float32 rounding (< 1 um, tests/pipeline/estimation/test_fusion.py).

    Its tensors live on ``model.device`` (build it from the model on the device it computes on);
    so do its outputs.
    """

    def __init__(self, model: BodyModel, surface: DownsampledSurface | None = None, dtype=torch.float32):
        self.model = model
        self.device = dev = model.device
        self.surface = surface or downsampled_surface()
        self.dtype = dtype
        a = model._anny
        self._anny = a
        self._vi = torch.as_tensor(self.surface.vertex_index, dtype=torch.long, device=dev)
        parents = [int(p) for p in a.bone_parents]
        self._parents = torch.tensor([0] + parents[1:], dtype=torch.long, device=dev)
        nb = len(parents)
        posed = model._pose_bone_index.tolist()  # bone index of each posable joint
        eff_nodes = [0] + posed  # effective bones: root + 19 posed
        node_of = {b: i for i, b in enumerate(eff_nodes)}
        eff = []  # nearest effective ancestor-or-self of every bone, as a node index
        for j in range(nb):
            b = j
            while b not in node_of:
                b = parents[b]
            eff.append(node_of[b])
        self._eff = torch.tensor(eff, dtype=torch.long, device=dev)
        # effective parent of each posed node, in a topological order (parents first)
        eff_parent = [0] + [eff[parents[b]] for b in posed]
        depth = [0] * len(eff_nodes)
        for i in range(1, len(eff_nodes)):
            d, p = 1, eff_parent[i]
            while p != 0:
                d, p = d + 1, eff_parent[p]
            depth[i] = d
        self._order = sorted(range(1, len(eff_nodes)), key=lambda i: (depth[i], i))
        self._eff_parent = eff_parent
        self._posed = torch.tensor(posed, dtype=torch.long, device=dev)
        # ancestors (inclusive) matrix for the reference-pose heads: w_c = sum_{b in path} q_off_b
        # (filled on the CPU, element by element, then moved)
        anc = torch.zeros(nb, nb, dtype=a.template_vertices.dtype, device="cpu")
        for c in range(nb):
            b = c
            while True:
                anc[c, b] = 1.0
                if b == 0:
                    break
                b = parents[b]
        self._anc = anc.to(dev)
        w_idx = a.vertex_bone_indices[self._vi].long()  # (n, 9)
        w = a.vertex_bone_weights[self._vi]  # (n, 9)
        nz = w > 0
        N = 1 + len(posed)
        pv = torch.arange(len(self._vi), device=dev)[:, None].expand_as(w_idx)[nz]  # (P,) kept vertex of each pair
        pb = w_idx[nz]  # (P,) bone
        pw = w[nz]  # (P,) weight
        # pairs grouped by bone (one batched product per bone in rest_state)
        o = torch.argsort(pb * len(self._vi) + pv)
        pv, pb, pw = pv[o], pb[o], pw[o]
        self._pair_vertex, self._pair_bone, self._pair_w = pv, pb, pw
        bones, counts = torch.unique_consecutive(pb, return_counts=True)
        ends = torch.cumsum(counts, 0)
        self._bone_segments = [(int(b), int(e - c), int(e)) for b, c, e in zip(bones, counts, ends)]
        # the (kept vertex, effective bone) slots that carry weight (~2.5 per vertex, at most 6),
        # ordered by effective bone (one batched product per effective bone in ``vertices``)
        slot = self._eff[pb] * len(self._vi) + pv
        uniq, self._pair_slot = torch.unique(slot, return_inverse=True)
        self._slot_node = uniq // len(self._vi)
        self._slot_vertex = uniq % len(self._vi)
        nodes, ncounts = torch.unique_consecutive(self._slot_node, return_counts=True)
        nends = torch.cumsum(ncounts, 0)
        self._node_segments = [(int(a_), int(e - c), int(e)) for a_, c, e in zip(nodes, ncounts, nends)]
        self._tmpl = a.template_vertices[self._vi]  # (n, 3)
        C = a.blendshapes.shape[0]
        self._bs = a.blendshapes[:, self._vi].reshape(C, -1)  # (C, n * 3)

    @property
    def num_nodes(self) -> int:
        return 1 + len(self._posed)

    def rest_state(self, phenotype: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-sample constants of the skinning for phenotypes (S, 6)."""
        a = self._anny
        dt, dev = a.template_vertices.dtype, self.device
        S = phenotype.shape[0]
        with default_device(dev):  # what Anny creates inside lives on the device too (as in BodyModel)
            _, ph, lc, fa = a.get_tensor_inputs(None, phenotype.to(dtype=dt, device=dev), None, None)
            coeffs = a._get_phenotype_blendshape_coefficients(ph, lc, fa)  # (S, C)
        n = self._tmpl.shape[0]
        rest_v = self._tmpl[None] + (coeffs @ self._bs).reshape(S, n, 3)  # (S, n, 3)
        h = a.template_bone_heads[None] + torch.einsum("cbd,sc->sbd", a.bone_heads_blendshapes, coeffs)
        if a.bone_orientation == "cached" and a.rest_orientation_refiner is None:
            import roma

            M = a.bone_template_orientation_matrices[None] + torch.einsum(
                "sa,akij->skij", coeffs, a.bone_orientation_blendshapes
            )
            with default_device(dev):
                R = roma.special_procrustes(M)
            if a.root_identity_orientation:
                R = torch.cat([torch.eye(3, dtype=dt, device=dev).expand(S, 1, 3, 3), R[:, 1:]], 1)
        else:  # other rig variants: Anny's own rest model (slower, same result)
            with default_device(dev):
                rm = a.get_rest_model(coeffs)
            R, h = rm["rest_bone_poses"][..., :3, :3], rm["rest_bone_poses"][..., :3, 3]
        U = a.reference_bone_orientations.to(dt)  # (nb, 3, 3), constant
        par = self._parents
        # identity-pose ("reference") bone poses W0_c = [U_c | w_c], w_c = sum over the path of
        # A_p (h_c - h_p) with A_p = U_p R_p^T (A_root = I); see anny.utils.kinematics.forward_kinematic
        A = U[None] @ R.transpose(-1, -2)
        A = torch.cat([torch.eye(3, dtype=dt, device=dev).expand(S, 1, 3, 3), A[:, 1:]], 1)
        q_off = (A[:, par] @ (h - h[:, par])[..., None])[..., 0]  # (S, nb, 3)
        w_ref = torch.einsum("cb,sbd->scd", self._anc, q_off)  # (S, nb, 3)
        # T0_c = W0_c P_c^-1 = [U_c R_c^T | w_c - U_c R_c^T h_c]
        G = U[None] @ R.transpose(-1, -2)
        t0 = w_ref - (G @ h[..., None])[..., 0]
        # per (kept vertex, bone) pair with a weight: w T0_j v_rest, summed onto the effective bones
        pv = self._pair_vertex
        rv = rest_v[:, pv]  # (S, P, 3)
        pj = torch.cat(
            [torch.baddbmm(t0[:, b, None, :], rv[:, s0:s1], G[:, b].transpose(1, 2)) for b, s0, s1 in self._bone_segments], 1
        )  # (S, P, 3): T0_j v_rest
        wj = self._pair_w[None, :, None].expand(S, -1, 1)
        vals = torch.cat([pj * wj, wj], -1)  # (S, P, 4)
        nslot = self._slot_vertex.shape[0]
        u = torch.zeros(S, nslot, 4, dtype=dt, device=dev).index_add(1, self._pair_slot, vals)  # (S, Q, 4)
        heads = w_ref[:, self._posed]  # (S, 19, 3) reference-pose heads of the posed joints
        return {"u": u.to(self.dtype), "heads": heads.to(self.dtype)}

    def vertices(self, state: dict, pose: torch.Tensor, global_orient: torch.Tensor, transl: torch.Tensor) -> torch.Tensor:
        """(S, n, 3) world positions of the kept vertices."""
        dt, dev = self.dtype, self.device
        S = pose.shape[0]
        D = euler_xyz_to_matrix(pose.to(dtype=dt, device=dev))  # (S, 19, 3, 3)
        heads = state["heads"]
        t_local = heads - (D @ heads[..., None])[..., 0]  # rotation of joint a about its head
        eye = torch.eye(3, dtype=dt, device=dev).expand(S, 3, 3)
        Zr = [eye] + [None] * len(self._order)
        Zt = [torch.zeros(S, 3, dtype=dt, device=dev)] + [None] * len(self._order)
        for i in self._order:  # Z_a = Z_parent [D_a | h_a - D_a h_a]
            p = self._eff_parent[i]
            Zr[i] = Zr[p] @ D[:, i - 1]
            Zt[i] = (Zr[p] @ t_local[:, i - 1, :, None])[..., 0] + Zt[p]
        Zr, Zt = torch.stack(Zr, 1), torch.stack(Zt, 1)  # (S, 20, 3, 3), (S, 20, 3)
        Z = torch.cat([Zr, Zt[..., None]], -1).transpose(-1, -2)  # (S, 20, 4, 3): [Z_a]^T
        u = state["u"]  # (S, Q, 4) per (vertex, effective bone) slot: weighted T0 v_rest, weight
        contrib = torch.cat([torch.bmm(u[:, s0:s1], Z[:, a_]) for a_, s0, s1 in self._node_segments], 1)
        n = self._vi.shape[0]
        v = torch.zeros(S, n, 3, dtype=dt, device=dev).index_add(1, self._slot_vertex, contrib)
        R_p = axis_angle_to_matrix(global_orient.to(dtype=dt, device=dev))
        return v @ R_p.transpose(-1, -2) + transl.to(dtype=dt, device=dev)[:, None, :]

    def __call__(self, params: BodyParams) -> torch.Tensor:
        params = params.to(device=self.device)
        state = self.rest_state(params.phenotype)
        return self.vertices(state, params.pose, params.global_orient, params.transl)


_FORWARDS: dict[int, tuple[BodyModel, DownsampledSurface, SurfaceForward]] = {}


def surface_forward(model: BodyModel, surface: DownsampledSurface | None = None) -> SurfaceForward:
    """The (cached per model and surface) :class:`SurfaceForward`, on ``model.device``."""
    surface = surface or downsampled_surface()
    key = (id(model), id(surface))
    hit = _FORWARDS.get(key)
    if hit is None or hit[0] is not model or hit[1] is not surface or hit[2].device != model.device:
        hit = (model, surface, SurfaceForward(model, surface))
        _FORWARDS[key] = hit
    return hit[2]


# ----------------------------------------------------------------------------------------------
# global offset (eq. 11-12)


def _as_points(points, dtype=torch.float32, device=None) -> torch.Tensor:
    """(K, 3) points of a SurfacePoints, an array or a tensor, in ``dtype`` on ``device`` (None: a
    tensor's own device, the CPU for an array)."""
    if isinstance(points, SurfacePoints):
        points = points.points
    if torch.is_tensor(points):
        t = points if device is None else points.to(device)
    else:
        t = torch.as_tensor(np.asarray(points), device="cpu" if device is None else device)
    return t.to(dtype).reshape(-1, 3)


def global_offset(
    dist_vertices: torch.Tensor,
    points,
    surface: DownsampledSurface | None = None,
    method: str = "icp",
    iters: int = 10,
    blend: float = 0.1,
    sigma_m=0.01,
    prior_cov: torch.Tensor | None = None,
    prior_center: torch.Tensor | None = None,
    point_var=None,
    tol_m: float = 5e-4,
) -> torch.Tensor:
    """t_offset (3,) float64 of paper eq. 11-12: shifting every sample by ``-t_offset`` makes them
    meet the measurements.

    dist_vertices: (S, V, 3) full Anny vertices or (S, n, 3) kept vertices of ``surface``
    points:        (K, 3) measurements (or a ``SurfacePoints``); ``sigma_m`` scalar or (K,) [m]
    method:
      * ``"paper"``: one step, t = mean over samples and measurements of (w_k - m_k), w_k the nearest
        vertex of each sample (eq. 11-12 literally);
      * ``"icp"`` (default): the same equation solved to its fixed point by Gauss-Newton on the
        translation (translation-only ICP over all samples at once), w_k the nearest *surface*
        point, each residual r = w_k - m_k weighted by ``n n^T + blend I`` (n the closest triangle's
        normal: point-to-plane, so tangential offsets are found too, with a little point-to-point
        where the normals leave a direction free) and by ``1 / (sigma_k^2 + v_k)``, v_k the spread
        of the samples' closest points to m_k (a point where the samples disagree says little
        about a common offset); ``point_var`` (K,) [m^2], if given, replaces v_k (``fuse`` passes the
        samples' spread there while aligning the ML mesh alone). ``prior_cov`` (3, 3) adds the Gaussian prior
        ``(t - prior_center)^T prior_cov^-1 (t - prior_center)`` (``fuse`` passes the image
        density's translation covariance): without it a translation-only fit of badly posed
        samples can slide far along a limb.

    Computes on the device of ``dist_vertices`` (the other tensors are moved there) and returns
    t_offset there (CPU vertices: a CPU result).
    """
    V = dist_vertices.detach().double()
    dev = V.device
    pts = _as_points(points, torch.float64, dev)
    K = pts.shape[0]
    if K == 0:
        return torch.zeros(3, dtype=torch.float64, device=dev)
    if method == "paper":
        _, w = nearest_vertex(V, pts)
        return (w - pts[None]).reshape(-1, 3).mean(0)
    if method != "icp":
        raise ValueError(f"unknown offset method {method!r}; expected 'icp' or 'paper'")
    surface = surface or downsampled_surface()
    vi, faces, _ = surface.torch_tensors(dev)
    if V.shape[1] != surface.num_vertices:
        V = V[:, vi]
    S = V.shape[0]
    sig2 = torch.as_tensor(sigma_m, dtype=torch.float64, device=dev).expand(K) ** 2
    tri = V[:, faces]  # (S, F, 3, 3)
    fn = torch.linalg.cross(tri[:, :, 1] - tri[:, :, 0], tri[:, :, 2] - tri[:, :, 0])
    fn = fn / fn.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    eye = torch.eye(3, dtype=torch.float64, device=dev)
    Lam = (torch.zeros(3, 3, dtype=torch.float64, device=dev) if prior_cov is None
           else torch.linalg.inv(prior_cov.to(dev).double()))
    c = torch.zeros(3, dtype=torch.float64, device=dev) if prior_center is None else prior_center.to(dev).double()
    t = torch.zeros(3, dtype=torch.float64, device=dev)
    for _ in range(max(1, int(iters))):
        # meshes shifted by -t vs points m  <=>  meshes vs points m + t
        _, w, face = point_to_surface(V, pts + t, surface, return_faces=True)
        r = w - (pts + t)  # (S, K, 3) = w' - m on the shifted meshes
        if point_var is None:
            spread = ((w - w.mean(0, keepdim=True)) ** 2).sum(-1).mean(0) / 3.0  # (K,)
        else:
            spread = torch.as_tensor(point_var, dtype=torch.float64, device=dev).expand(K)
        wk = (1.0 / (S * (sig2 + spread)))[None, :, None, None]  # (1, K, 1, 1)
        n = fn[torch.arange(S, device=dev)[:, None], face]  # (S, K, 3)
        Wm = (n[..., :, None] * n[..., None, :] + blend * eye) * wk  # (S, K, 3, 3)
        A = Wm.sum((0, 1)) + Lam
        b = (Wm @ r[..., None]).sum((0, 1))[:, 0] - Lam @ (t - c)
        delta = torch.linalg.solve(A, b)
        t = t + delta
        if float(delta.norm()) < tol_m:
            break
    return t


# ----------------------------------------------------------------------------------------------
# fusion (eq. 13-14)


# the allowed values of the string fields of FusionConfig
METHODS = ("sf", "offset", "cs")
DATA_TERMS = ("gaussian", "paper")
PRIORS = ("sample", "density")
OFFSETS = ("paper", "icp", "none")
OFFSET_FROM = ("ml", "samples")
ROBUST = ("none", "geman-mcclure", "cauchy")
SPACES = ("auto", "params", "latent")
_CHOICES = {"method": METHODS, "data_term": DATA_TERMS, "prior": PRIORS, "offset": OFFSETS,
            "offset_from": OFFSET_FROM, "robust": ROBUST, "space": SPACES}


@dataclasses.dataclass(frozen=True)
class FusionConfig:
    """Settings of :func:`fuse` (one object instead of loose keyword switches, like an options
    struct: build it once, pass it to every update; ``dataclasses.replace(cfg, iters=30)`` for a
    variant). The defaults are the pipeline's; the module docstring and docs/estimator.md
    ("Sensor fusion") give the reasoning and the measured numbers. The string fields are checked
    on construction (ValueError naming the field and the value).

    alpha:      weight of the paper's data term (``data_term="paper"``: alpha / K sum_k d_k); a
                float, default 0.01 (tuned against ProHMR's density, negligible against ours)
    method:     "sf" (default: global offset + local optimisation, the paper's SF), "offset" (the
                offset only, no optimisation) or "cs" (the closest-sample baseline: no offset, no
                optimisation, ``ml`` = :func:`closest_sample`)
    iters:      L-BFGS iterations, an int >= 0 (``max_iter`` of one ``torch.optim.LBFGS.step``,
                strong Wolfe, lr 1; 0 = no step); used by method "sf" only. Default 10.
    data_term:  "gaussian" (default: sum_k d_k^2 / 2 sigma_k^2, the measurement log-likelihood,
                sigma_k = max(measurements.sigma_m, sigma_floor_m)) or "paper" (alpha / K sum_k d_k)
    prior:      "sample" (default: each sample anchored at its image-density draw,
                1/2 (x - x_s)^T P (x - x_s), its measurements perturbed by its own noise draw:
                randomise-then-optimise) or "density" (-log p(theta | I) for every sample: the
                paper's, all samples drift towards one mode). The ML candidate always uses -log p.
    optimise_phenotype: False (default): optimise pose, global orientation and translation (63
                numbers), the phenotype held at each sample's value; True: all 69 (~10x slower)
    perturb:    with prior="sample", perturb each sample's measurements by N(0, sigma_k^2)
                (default True); False: every sample sees the measured points
    sigma_floor_m: floor of the measurement standard deviation sigma_k [m] (a float > 0, default
                0.005); also replaces a non-finite ``sigma_m``
    offset:     the global offset (eq. 11-12): "paper" (default: one step, nearest vertices),
                "icp" (iterated to its fixed point, see :func:`global_offset`) or "none"
    offset_from: "ml" (default: the paper's text, nearest vertices of V_ML) or "samples" (eq. 11's
                expectation over the samples)
    free_offset: False (default): the density sees the shifted translation (the offset is only the
                starting point, a wrong one is pulled back); True: the paper's behaviour, the offset
                is not charged to the density
    offset_gate: True (default): keep the offset only for the candidates whose starting objective it
                lowers (applies when ``free_offset`` is False and ``offset`` is not "none")
    include_ml: True (default): optimise the image ML pose too (density prior, unperturbed points)
                as one more candidate for ``ml``; False: ``ml`` is the best optimised sample
    clamp_limits: True (default): clamp the optimised poses to the joint limits and the phenotype
                to [0, 1] before the final objective (the latent path decodes within them)
    robust:     the data term's loss on the point-to-surface distance d_k (with data_term
                "gaussian"): "none" (default: d^2 / 2 sigma^2), "geman-mcclure"
                (d^2 / 2 sigma^2 * c^2 / (c^2 + d^2): bounded by c^2 / 2 sigma^2, a point far from
                every sample surface stops pulling) or "cauchy" (c^2 / 2 sigma^2 log(1 + d^2 / c^2):
                grows only logarithmically); both equal the Gaussian term for d << c
    robust_scale_m: c [m] of the robust loss (a float > 0, default 0.10: a point 10 cm from the
                surface already pulls only half as hard as the Gaussian term would under
                Geman-McClure; the samples' real errors are 10-30 cm, so smaller scales also mute
                genuine measurements)
    free_space_sigma_m: the free-space term's scale [m] (a float > 0, default 0.01): a kept
                surface vertex at depth e inside a free-space capsule costs e^2 / 2 sigma^2
    support_sigma_m: the support term's scale [m] (a float > 0, default 0.01, the estimator's
                ``floor_sigma_m`` / ``seat_sigma_m``): with ``fuse(..., support=...)`` every
                candidate pays (h - h0)^2 / 2 sigma^2 for each support it rests on, h the soft-min
                height of its kept foot vertices (the floor, h0 = 0: standing, and on a chair), of
                its kept pelvis and thigh vertices (a chair's seat, h0 = the seat's top) or of all
                its kept vertices (a bed, h0 = the mattress's top): :func:`support_cost`, the
                camera estimator's own definitions (``EstimatorConfig``), so fusion holds the body
                where the fit put it
    floor_softmin_m: the floor term's temperature tau [m] (a float > 0, default 0.005, the
                estimator's ``floor_softmin_m``); its soft-min is the estimator's "mean" form,
                -tau log(mean exp(-z / tau)) (above the lowest vertex: a flat sole counts)
    seat_softmin_m: the seat and bed terms' temperature [m] (a float > 0, default 0.002, the
                estimator's ``seat_softmin_m``); a plain soft-min, -tau log sum exp(-z / tau)
    space:      where the samples are optimised: "auto" (default: the distribution's latent space
                where it has one, else the Gaussian's whitened parameters), "params" or "latent"
    latent_free_offset: True (default): in the latent space the global offset is not charged to
                the density (``free_offset`` for that path only; the paper's code optimises the
                flow's latent with the translation outside it). Measured on the committed flow, the
                standing preset's two views, 10 true points: ML joint error 758 -> 143 mm and
                223 -> 172 mm, against 758 -> 371 and 223 -> 222 with the charged, gated offset
                (the flow is narrow in depth given the pose, so the gate drops the offset).
    latent_align: True (default): in the latent space, before the local optimisation, each
                candidate is aligned to the points by yaw + translation from four yaw starts
                (:func:`pipeline.estimation.registration.align_yaw`), the aligned start kept where it
                lowers the candidate's objective (the move is charged to its latent prior): the
                global search a wide posterior (no person detected) needs
    latent_polish: the number of best candidates (by objective after the optimisation) that are
                optimised further, an int >= 0 (default 6; 0: none): the ML after fusion is chosen
                among candidates, and with a wide posterior the shared L-BFGS leaves them ~10-50 cm
                from the points
    latent_polish_iters: L-BFGS iterations of that further optimisation (an int >= 0, default 40)
    """

    alpha: float = 0.01
    method: str = "sf"
    iters: int = 10
    data_term: str = "gaussian"
    prior: str = "sample"
    optimise_phenotype: bool = False
    perturb: bool = True
    sigma_floor_m: float = 0.005
    offset: str = "paper"
    offset_from: str = "ml"
    free_offset: bool = False
    offset_gate: bool = True
    include_ml: bool = True
    clamp_limits: bool = True
    robust: str = "none"
    robust_scale_m: float = 0.10
    free_space_sigma_m: float = 0.01
    support_sigma_m: float = 0.01
    floor_softmin_m: float = 0.005
    seat_softmin_m: float = 0.002
    space: str = "auto"
    latent_free_offset: bool = True
    latent_align: bool = True
    latent_polish: int = 6
    latent_polish_iters: int = 40

    def __post_init__(self):
        for name, allowed in _CHOICES.items():
            value = getattr(self, name)
            if value not in allowed:
                raise ValueError(f"FusionConfig.{name}: unknown value {value!r}; expected one of {allowed}")
        for name in ("robust_scale_m", "free_space_sigma_m", "support_sigma_m", "floor_softmin_m", "seat_softmin_m"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"FusionConfig.{name}: expected a finite float > 0 (got {value!r})")
        for name in ("iters", "latent_polish", "latent_polish_iters"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 0:
                raise ValueError(f"FusionConfig.{name}: expected an int >= 0 (got {value!r})")
        if self.robust != "none" and self.data_term != "gaussian":
            raise ValueError(f"FusionConfig.robust: {self.robust!r} needs data_term 'gaussian' (got {self.data_term!r})")


@dataclasses.dataclass
class FusionResult:
    """Outcome of one fusion update.

    samples:    BodyParams (S): the optimised samples (translation shifted by -t_offset, pose clamped
                to the joint limits)
    ml:         BodyParams (1): the candidate with the lowest posterior objective ``loss`` (the
                optimised image ML pose, or one of the samples): the ML pose after fusion
    t_offset:   (3,) float64 the global offset of this update [m] (eq. 11)
    loss:       (S,) float64 posterior objective of each optimised sample:
                ``1/2 (x + o - mean)^T P (x + o - mean)`` (= -log p(x + o | I) up to its constant;
                o = the accumulated offset) + the data term with the unperturbed measurements
    ml_loss:    the same for ``ml``
    ml_source:  "ml" (the optimised image ML pose won) or "sample <i>"
    timings:    seconds: "rest", "offset", "optimise", "final", "total"
    iterations: objective evaluations of the optimiser (all samples at once)
    diagnostics: mean point-to-surface distance [m] over samples before / after, settings, ...
    """

    samples: BodyParams
    ml: BodyParams
    t_offset: torch.Tensor
    loss: torch.Tensor
    ml_loss: float
    ml_source: str
    timings: dict
    iterations: int
    diagnostics: dict = dataclasses.field(default_factory=dict)


def _measurement_sigmas(measurements: SurfacePoints, floor: float, device=None) -> torch.Tensor:
    """(K,) float64 sigma_k = max(sigma_m, floor), a non-finite sigma_m replaced by the floor."""
    s = np.asarray(measurements.sigma_m, dtype=np.float64)
    s = np.where(np.isfinite(s), s, floor)
    return torch.as_tensor(np.maximum(s, floor), device="cpu" if device is None else device)


def _noise(S: int, K: int, seed: int, device=None) -> torch.Tensor:
    """(S, K, 3) standard normal draws, column k from its own generator (seed, k): the draw of a
    measurement does not change when more measurements are added later. Drawn on the CPU (the same
    numbers on every device), then moved to ``device``."""
    cols = []
    for k in range(K):
        g = torch.Generator().manual_seed(int(seed) * 1_000_003 + 7919 * k + 1)
        cols.append(torch.randn(S, 3, generator=g, dtype=torch.float64, device="cpu"))
    out = torch.stack(cols, 1) if cols else torch.zeros(S, 0, 3, dtype=torch.float64, device="cpu")
    return out if device is None else out.to(device)


def _fusion_state(dist: PoseDistribution) -> tuple[torch.Tensor, torch.Tensor]:
    """(anchor (S, 69) in the image frame, accumulated offset (3,)) from an earlier fusion, or the
    samples themselves and 0; on the device of the distribution's samples."""
    dev = dist.samples.pose.device
    st = dist.diagnostics.get("fusion_state") if dist.diagnostics else None
    if st is not None and st["anchor"].shape[0] == dist.num_samples:
        return st["anchor"].to(dev).double(), st["t_offset_total"].to(dev).double()
    return params_to_vector(dist.samples).double(), torch.zeros(3, dtype=torch.float64, device=dev)


# the objective (eq. 14) of the R candidates: rows [ml (if included), samples]


@dataclasses.dataclass(frozen=True)
class _Objective:
    """The constants of one update's objective, for R = r0 + S candidates (row 0 = the image ML
    pose when ``r0 == 1``, then the S samples).

    fwd, surface: the fast posed coarse surface and its triangles (n kept vertices)
    sigma:      (K,) float64 measurement standard deviations sigma_k [m]
    mean:       (69,) float64 image-density mean (image frame)
    chol:       (69, 69) float64 lower Cholesky factor L of the image precision P = L L^T
    anchor:     (S, 69) float64 each sample's image-density draw (image frame)
    o_vec:      (69,) float64 the accumulated offset placed in the translation slot (zero unless
                ``free_offset``): a candidate x is x + o_vec in the image frame
    r0:         1 if row 0 is the ML candidate, else 0
    data_term, alpha, robust, robust_scale: see :class:`FusionConfig`
    free_space: (C, 7) float64 capsules [start (3), end (3), radius] or None
    free_space_sigma: the free-space term's scale [m]
    support:    the map's support terms (:class:`SupportTerms`) or None
    """

    fwd: SurfaceForward
    surface: DownsampledSurface
    sigma: torch.Tensor
    mean: torch.Tensor
    chol: torch.Tensor
    anchor: torch.Tensor
    o_vec: torch.Tensor
    r0: int
    data_term: str
    alpha: float
    robust: str = "none"
    robust_scale: float = 0.10
    free_space: torch.Tensor | None = None
    free_space_sigma: float = 0.01
    support: SupportTerms | None = None


def _data_cost(d: torch.Tensor, sigma: torch.Tensor, data_term: str, alpha: float, robust: str = "none",
               scale: float = 0.10) -> torch.Tensor:
    """Data term of each candidate: distances d (R, K) [m] -> (R,) float64.

    "gaussian": sum_k d_k^2 / (2 sigma_k^2), sigma (K,), or with ``robust`` (scale c [m])
    "geman-mcclure": sum_k d_k^2 / (2 sigma_k^2) c^2 / (c^2 + d_k^2), "cauchy":
    sum_k c^2 / (2 sigma_k^2) log(1 + d_k^2 / c^2); "paper": alpha / K sum_k d_k."""
    d = d.double()
    if data_term == "gaussian":
        if robust == "none":
            return (0.5 * d**2 / sigma[None] ** 2).sum(-1)
        c2 = float(scale) ** 2
        if robust == "geman-mcclure":
            return (0.5 * d**2 / sigma[None] ** 2 * (c2 / (c2 + d**2))).sum(-1)
        return (0.5 * c2 / sigma[None] ** 2 * torch.log1p(d**2 / c2)).sum(-1)
    return alpha / max(d.shape[-1], 1) * d.sum(-1)


def capsule_tensor(capsules, device=None) -> torch.Tensor | None:
    """(C, 7) float64 [start, end, radius] of FreeSpaceCapsules (None for none), on ``device``
    (None: the CPU)."""
    caps = list(capsules or [])
    if not caps:
        return None
    rows = []
    for i, c in enumerate(caps):
        if not isinstance(c, FreeSpaceCapsule):
            raise TypeError(f"fuse: free_space[{i}] must be a FreeSpaceCapsule (got {type(c).__name__})")
        rows.append(np.r_[c.start, c.end, c.radius])
    return torch.as_tensor(np.stack(rows), dtype=torch.float64, device="cpu" if device is None else device)


def free_space_cost(verts: torch.Tensor, capsules: torch.Tensor, sigma: float) -> torch.Tensor:
    """The free-space term of each candidate: kept vertices verts (R, n, 3) [m], capsules (C, 7)
    -> (R,) float64 sum over vertices and capsules of e^2 / (2 sigma^2), e = max(0, radius -
    distance to the capsule's axis segment) the vertex's depth inside the capsule."""
    v = verts.double()
    capsules = capsules.to(v.device)
    a, b, r = capsules[:, 0:3], capsules[:, 3:6], capsules[:, 6]
    ab = b - a  # (C, 3)
    L2 = (ab * ab).sum(-1).clamp_min(1e-18)
    rel = v[:, None] - a[None, :, None]  # (R, C, n, 3)
    t = ((rel * ab[None, :, None]).sum(-1) / L2[None, :, None]).clamp(0.0, 1.0)  # (R, C, n)
    dist = torch.sqrt(((rel - t[..., None] * ab[None, :, None]) ** 2).sum(-1) + 1e-18)
    e = torch.relu(r[None, :, None] - dist)
    return (0.5 * e**2 / float(sigma) ** 2).sum((1, 2))


@dataclasses.dataclass(frozen=True)
class SupportTerms:
    """The map's supports one fusion update holds the candidates to (:func:`support_terms`).

    terms:   ((kept-vertex index (m,) int64, height h0 [m], tau [m], mean), ...): each a group of
             kept vertices whose soft-min height must be h0 (the feet on the floor, a seat under the
             pelvis and thighs, a mattress under the body); mean: the soft-min's "mean" form (+ tau
             log m: the estimator's floor term) or the plain one (its seat and bed terms)
    sigma:   the terms' scale [m]
    """

    terms: tuple
    sigma: float


def support_terms(model: BodyModel, surface: DownsampledSurface, support, sigma: float,
                  floor_softmin: float = 0.005, seat_softmin: float = 0.002) -> SupportTerms | None:
    """The support terms of ``support`` (a ``Support``, "floor" or None; the estimator's
    ``support_hint``) for the kept vertices of ``surface``: standing on the floor, the kept foot
    vertices at z = 0; on a chair, the feet on the floor and the kept pelvis and thigh vertices on
    the seat's top; on a bed, every kept vertex on the mattress's top (as the camera estimator's
    floor, seat and bed terms, ``pipeline.estimation.estimator``). None for no support. The
    indices live on ``model.device``."""
    from pipeline.sensing.detections import as_support

    sup = as_support(support)
    if sup is None:
        return None
    parts = np.asarray(model.vertex_parts)[np.asarray(surface.vertex_index)]
    ids = skeleton.BODY_PART_IDS
    dev = model.device

    def group(names):
        return torch.as_tensor(np.nonzero(np.isin(parts, [ids[n] for n in names]))[0], device=dev).long()

    terms = []
    if sup.kind in ("floor", "chair"):
        terms.append((group(("foot.L", "foot.R")), 0.0, float(floor_softmin), True))
    if sup.kind == "chair":
        terms.append((group(("pelvis", "thigh.L", "thigh.R")), float(sup.height_m), float(seat_softmin), False))
    elif sup.kind == "bed":
        terms.append((torch.arange(len(parts), device=dev), float(sup.height_m), float(seat_softmin), False))
    terms = tuple(t for t in terms if t[0].numel())
    return SupportTerms(terms, float(sigma)) if terms else None


def support_cost(verts: torch.Tensor, support: SupportTerms) -> torch.Tensor:
    """The support term of each candidate: kept vertices verts (R, n, 3) [m] -> (R,) float64
    sum over the terms of (softmin_tau(z of the group) - h0)^2 / (2 sigma^2), softmin_tau(z) =
    -tau log sum exp(-z / tau) (+ tau log m, m the group's size, in the "mean" form)."""
    z = verts[..., 2].double()
    cost = torch.zeros(verts.shape[0], dtype=torch.float64, device=verts.device)
    for idx, h0, tau, mean in support.terms:
        low = -tau * torch.logsumexp(-z[:, idx.to(z.device)] / tau, 1)
        if mean:
            low = low + tau * math.log(idx.numel())
        cost = cost + 0.5 * ((low - h0) / support.sigma) ** 2
    return cost


def _surface_cost(obj: "_Objective", verts: torch.Tensor, pts_rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Data term (+ the free-space term) of posed kept vertices verts (R, n, 3) against pts_rows
    (R, K, 3). -> (cost (R,) float64, distances d (R, K) float32 [m])."""
    if pts_rows.shape[1]:
        d, _ = point_to_surface(verts, pts_rows, obj.surface)
        cost = _data_cost(d, obj.sigma, obj.data_term, obj.alpha, obj.robust, obj.robust_scale)
    else:
        d = torch.zeros(verts.shape[0], 0, dtype=verts.dtype, device=verts.device)
        cost = torch.zeros(verts.shape[0], dtype=torch.float64, device=verts.device)
    if obj.free_space is not None:
        cost = cost + free_space_cost(verts, obj.free_space, obj.free_space_sigma)
    if obj.support is not None:
        cost = cost + support_cost(verts, obj.support)
    return cost, d


def _mahalanobis(x: torch.Tensor, mean: torch.Tensor, chol: torch.Tensor) -> torch.Tensor:
    """1/2 (x - mean)^T P (x - mean) for x (R, 69) float64 in the image frame, P = chol chol^T
    (69, 69): -log p(x | I) up to its constant. -> (R,) float64."""
    y = (x - mean) @ chol
    return 0.5 * (y * y).sum(-1)


def _candidate_costs(obj: _Objective, x: torch.Tensor, pts_rows: torch.Tensor, state: dict | None,
                     prior: str) -> tuple[torch.Tensor, torch.Tensor]:
    """Objective of every candidate (differentiable w.r.t. x).

    x:        (R, 69) float64 candidate parameters (fusion frame: the image frame minus o_vec)
    pts_rows: (R, K, 3) float32 each candidate's measurement points
    state:    ``SurfaceForward.rest_state`` of the R candidates (phenotype held), or None to
              recompute it from x's phenotype clamped to [0, 1]
    prior:    "density" (-log p for all) or "sample" (rows r0: anchored at ``obj.anchor``; row 0,
              the ML candidate, keeps -log p)
    -> (cost (R,) float64 = density term + data term, distances d (R, K) float32 [m])
    """
    p = vector_to_params(x)
    if state is None:
        state = obj.fwd.rest_state(p.phenotype.clamp(0.0, 1.0))
    verts = obj.fwd.vertices(state, p.pose, p.global_orient, p.transl)
    if obj.robust == "none" and obj.free_space is None and obj.support is None:  # the original path, bit for bit
        d, _ = point_to_surface(verts, pts_rows, obj.surface)
        data = _data_cost(d, obj.sigma, obj.data_term, obj.alpha)
    else:
        data, d = _surface_cost(obj, verts, pts_rows)
    dens = _mahalanobis(x + obj.o_vec, obj.mean, obj.chol)
    if prior == "sample":  # each sample anchored at its image-density draw (image frame)
        y = (x[obj.r0 :] + obj.o_vec - obj.anchor) @ obj.chol
        pr = torch.cat([dens[: obj.r0], 0.5 * (y * y).sum(-1)])
    else:
        pr = dens
    return pr + data, d


# the steps of fuse


def _unoptimised_result(model: BodyModel, dist: PoseDistribution, measurements: SurfacePoints, method: str,
                        surface: DownsampledSurface, t_start: float) -> FusionResult:
    """The result for method "cs" (ml = :func:`closest_sample`) or for no measurements (ml = the
    image ML): samples unchanged, zero offset, zero (S,) loss, ``ml_loss`` NaN."""
    K, S = len(measurements), dist.num_samples
    best = closest_sample(model, dist, measurements, surface=surface) if K else dist.ml
    timings = {"total": time.perf_counter() - t_start}
    dev = model.device
    zero = torch.zeros(S, dtype=torch.float64, device=dev)
    return FusionResult(dist.samples, best, torch.zeros(3, dtype=torch.float64, device=dev), zero, float("nan"),
                        "closest sample" if K else "ml", timings, 0, {"method": method, "K": K})


def _candidates(dist: PoseDistribution, include_ml: bool) -> tuple[torch.Tensor, int]:
    """(X0 (R, 69) float64: [ml (1) if include_ml, samples (S)], r0 = the row of the first sample)."""
    X0 = params_to_vector(dist.samples).double()
    if include_ml:
        X0 = torch.cat([params_to_vector(dist.ml).double(), X0], 0)
    return X0, (1 if include_ml else 0)


_REST_CACHE: list[tuple[SurfaceForward, torch.Tensor, dict, torch.Tensor]] = []  # the last two


def _rest_and_vertices(fwd: SurfaceForward, X0: torch.Tensor) -> tuple[dict, torch.Tensor]:
    """Without gradient: (rest state of the R candidates' phenotypes, their posed kept vertices
    V0 (R, n, 3) float32) for X0 (R, 69).

    The last two results are kept and returned again for the same ``fwd`` and an equal X0 (the
    occlusion suite fuses eight measurement sets into one camera posterior): the same tensors, not
    recomputed (neither is modified downstream)."""
    for f, x, state, V0 in _REST_CACHE:
        if f is fwd and x.shape == X0.shape and torch.equal(x, X0):
            return state, V0
    with torch.no_grad():
        state = fwd.rest_state(X0[:, SLICES["phenotype"]])
        p0 = vector_to_params(X0)
        V0 = fwd.vertices(state, p0.pose, p0.global_orient, p0.transl)
    _REST_CACHE.append((fwd, X0.clone(), state, V0))
    del _REST_CACHE[:-2]
    return state, V0


def _update_offset(cfg: FusionConfig, fwd: SurfaceForward, surface: DownsampledSurface, dist: PoseDistribution,
                   V0: torch.Tensor, r0: int, pts: torch.Tensor, sig: torch.Tensor,
                   o_prev: torch.Tensor) -> torch.Tensor:
    """t_offset (3,) float64 of this update (eq. 11-12; zero for ``offset="none"``).

    V0: (R, n, 3) candidates' kept vertices (rows r0: the samples); pts (K, 3) float32; sig (K,);
    o_prev (3,) the accumulated offset of earlier updates (the prior's centre is -o_prev, its
    covariance the image density's translation covariance)."""
    if cfg.offset == "none":
        return torch.zeros(3, dtype=torch.float64, device=V0.device)
    cov_t = dist.covariance[SLICES["transl"], SLICES["transl"]]
    if cfg.offset_from == "ml":  # the paper's text: nearest vertices of V_ML
        if r0:
            Voff = V0[:1]
        else:
            with torch.no_grad():
                pm = dist.ml
                Voff = fwd.vertices(fwd.rest_state(pm.phenotype.double()), pm.pose, pm.global_orient, pm.transl)
    else:  # "samples", the paper's eq. 11: expectation over the samples
        Voff = V0[r0:]
    with torch.no_grad():  # sigma_mesh-like spread of the samples' surfaces at each measurement
        _, wq = point_to_surface(V0[r0:], pts, surface)
        pvar = ((wq.double() - wq.double().mean(0, keepdim=True)) ** 2).sum(-1).mean(0) / 3.0
    return global_offset(Voff, pts, surface, method=cfg.offset, sigma_m=sig, prior_cov=cov_t, prior_center=-o_prev,
                         point_var=pvar if cfg.offset_from == "ml" else None)


def _measurement_rows(pts: torch.Tensor, R: int, r0: int, sig: torch.Tensor, perturbed: bool,
                      seed: int) -> torch.Tensor:
    """(R, K, 3) float32 per-candidate measurement points from pts (K, 3): the ML row unperturbed,
    the sample rows r0: plus sigma_k times their own noise draw (:func:`_noise`) if ``perturbed``
    (randomised maximum likelihood)."""
    rows = pts[None].expand(R, -1, -1).double().clone()
    if perturbed:
        rows[r0:] += _noise(R - r0, pts.shape[0], seed, pts.device) * sig[None, :, None]
    return rows.float()


def _starting_points(obj: _Objective, X0: torch.Tensor, t_off: torch.Tensor, pts_rows: torch.Tensor,
                     state: dict | None, cfg: FusionConfig) -> tuple[torch.Tensor, torch.Tensor | None]:
    """Where the optimisation starts: the candidates X0 (R, 69) shifted by -t_off (3,) so that they
    meet the measurements; with ``cfg.offset_gate`` (and a charged, non-zero offset) the shift is
    kept only for the candidates whose starting objective it lowers (a wrong offset is a bad
    starting point: the density charges it and the nearest-surface data term has local minima).

    pts_rows (R, K, 3), state as in :func:`_candidate_costs`.
    -> (starting points (R, 69) float64, kept (R,) bool or None when not gated)."""
    X0s = X0.clone()
    X0s[:, SLICES["transl"]] -= t_off
    if not (cfg.offset_gate and not cfg.free_offset and cfg.offset != "none"):
        return X0s, None
    with torch.no_grad():
        c_shift, _ = _candidate_costs(obj, X0s, pts_rows, state, cfg.prior)
        c_keep, _ = _candidate_costs(obj, X0, pts_rows, state, cfg.prior)
    gated = c_shift <= c_keep
    return torch.where(gated[:, None], X0s, X0), gated


def _whitening(precision: torch.Tensor, nopt: int) -> torch.Tensor:
    """L^-T (nopt, nopt) float64 for the leading block P = precision[:nopt, :nopt] = L L^T: the
    optimised coordinates x[:, :nopt] = x0 + z L^-1, so the density term is 1/2 |z|^2."""
    L = torch.linalg.cholesky(precision[:nopt, :nopt])
    return torch.linalg.solve_triangular(L.T, torch.eye(nopt, dtype=torch.float64, device=L.device), upper=True)


def _from_whitened(z: torch.Tensor, X0s: torch.Tensor, minv_t: torch.Tensor) -> torch.Tensor:
    """Candidates (R, 69) from whitened steps z (R, nopt): the first nopt parameters X0s + z L^-1,
    the rest (the phenotype, when nopt = 63) held at X0s."""
    nopt = z.shape[1]
    xo = X0s[:, :nopt] + z @ minv_t.T
    return xo if nopt == X0s.shape[1] else torch.cat([xo, X0s[:, nopt:]], 1)


def _optimise(obj: _Objective, X0s: torch.Tensor, minv_t: torch.Tensor, pts_rows: torch.Tensor, state: dict | None,
              prior: str, iters: int) -> tuple[torch.Tensor, int]:
    """L-BFGS (strong Wolfe, lr 1, ``max_iter=iters``) on the whitened coordinates of all R
    candidates at once (one objective: the sum of theirs), starting at X0s (R, 69).

    minv_t: (nopt, nopt) from :func:`_whitening`; pts_rows (R, K, 3); state as in
    :func:`_candidate_costs`. -> (optimised candidates (R, 69) float64, objective evaluations)."""
    z = torch.zeros(X0s.shape[0], minv_t.shape[0], dtype=torch.float64, device=X0s.device, requires_grad=True)
    evaluations = 0
    if iters > 0:
        evaluations = _lbfgs_sum(z, iters, lambda zz: _candidate_costs(obj, _from_whitened(zz, X0s, minv_t), pts_rows,
                                                                       state, prior)[0])
    return _from_whitened(z.detach(), X0s, minv_t), evaluations


def _clamp_to_limits(X: torch.Tensor) -> torch.Tensor:
    """X (R, 69) with the pose clamped to the joint limits and the phenotype to [0, 1]."""
    from pipeline.body.joint_limits import default_joint_limits

    p = vector_to_params(X)
    return params_to_vector(BodyParams(default_joint_limits().clamp(p.pose), p.global_orient, p.transl,
                                       p.phenotype.clamp(0.0, 1.0))).double()


def _final_objective(obj: _Objective, X: torch.Tensor, pts: torch.Tensor, state: dict | None,
                     clamp_limits: bool) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The optimised candidates X (R, 69), detached (and clamped, if ``clamp_limits``), and their
    posterior objective: -log p for every row, the unperturbed measurements pts (K, 3).
    -> (X (R, 69) float64, objective (R,) float64, distances (R, K) float32 [m])."""
    X = X.detach().clone()
    if clamp_limits:
        X = _clamp_to_limits(X)
    with torch.no_grad():
        post, d_after = _candidate_costs(obj, X, pts[None].expand(X.shape[0], -1, -1), state, "density")
    return X, post, d_after


def _diagnostics(cfg: FusionConfig, K: int, S: int, d_before: float, gated: torch.Tensor | None,
                 d_after: torch.Tensor, r0: int, o_total: torch.Tensor, anchor: torch.Tensor) -> dict:
    """``FusionResult.diagnostics`` of an optimised update; d_after (R, K), gated (R,) bool or None
    (no gate), o_total (3,) the accumulated offset, anchor (S, 69) (read back by
    :func:`posterior_after`)."""
    return {
        "method": cfg.method, "K": K, "S": S, "data_term": cfg.data_term, "prior": cfg.prior,
        "optimise_phenotype": cfg.optimise_phenotype,
        "mean_distance_before_m": d_before,
        "offset_kept": None if gated is None else int(gated.sum()),
        "mean_distance_after_m": float(d_after[r0:].double().mean()),
        "t_offset_total": o_total,
        "anchor": anchor,
    }


def _uses_latent(dist: PoseDistributionBase, cfg: FusionConfig) -> bool:
    """Whether :func:`fuse` optimises ``dist`` in its latent space (``cfg.space``); a clear error
    for a distribution that has neither the space asked for nor a Gaussian precision."""
    has_latent = bool(getattr(dist, "has_latent", False))
    if cfg.space == "latent" and not has_latent:
        raise ValueError(f"FusionConfig.space: 'latent' but {type(dist).__name__} has no latent space")
    latent = has_latent and cfg.space != "params"
    if not latent and getattr(dist, "precision", None) is None:
        raise TypeError(f"fuse: {type(dist).__name__} has neither a latent space (encode/decode) nor a Gaussian "
                        f"precision; fusion needs one of them")
    return latent


def fuse(
    model: BodyModel,
    dist: PoseDistributionBase,
    measurements: SurfacePoints,
    config: FusionConfig = FusionConfig(),
    *,
    seed: int = 0,
    surface: DownsampledSurface | None = None,
    free_space=None,
    support=None,
) -> FusionResult:
    """Fuse surface measurements into ``dist`` (paper Sec. "Sensor Fusion"); see the module docstring.

    config:     the settings (:class:`FusionConfig`; the defaults are the pipeline's)
    seed:       measurement-noise draws of the samples (deterministic)
    surface:    the down-sampled surface (default: :func:`pipeline.body.surface.downsampled_surface`)
    free_space: FreeSpaceCapsules (e.g. touches that met nothing): sample surfaces crossing them are
                penalised (:func:`free_space_cost`); with none, the result is that of no argument
    support:    what the robot's map says the person rests on (a ``Support``, "floor" or None: the
                estimator's ``support_hint``): every candidate is held to it (:func:`support_cost`;
                the image density's Gaussian holds a soft-min support only along its lowest vertex,
                so without it a point on a hand may lift a seated person's feet off the floor);
                None: no support term (the result of no argument)
    """
    cfg = config
    t_start = time.perf_counter()
    timings: dict[str, float] = {}
    dev = model.device  # computes there; the inputs and the result are on the CPU
    dist = to_device(dist, dev)  # itself on the CPU
    surface = surface or downsampled_surface()
    fwd = surface_forward(model, surface)
    K, S = len(measurements), dist.num_samples
    pts = _as_points(measurements, torch.float32, dev)  # (K, 3)
    sig = _measurement_sigmas(measurements, cfg.sigma_floor_m, dev)  # (K,)
    caps = capsule_tensor(free_space, dev)
    latent = _uses_latent(dist, cfg)
    if latent:  # the distribution's own decode carries any earlier offset (its frame's)
        anchor, o_prev = _latent_fusion_state(dist), torch.zeros(3, dtype=torch.float64, device=dev)
        chol = None
    else:
        anchor, o_prev = _fusion_state(dist)
        chol = torch.linalg.cholesky(dist.precision)  # (69, 69); before the early return: raises for any method
    if cfg.method == "cs" or (K == 0 and caps is None):
        return _result_to_cpu(_unoptimised_result(model, dist, measurements, cfg.method, surface, t_start))

    X0, r0 = _candidates(dist, cfg.include_ml)  # (R, 69): [ml, samples]
    R = X0.shape[0]
    t = time.perf_counter()
    state, V0 = _rest_and_vertices(fwd, X0)
    timings["rest"] = time.perf_counter() - t

    t = time.perf_counter()
    t_off = (_update_offset(cfg, fwd, surface, dist, V0, r0, pts, sig, o_prev) if K
             else torch.zeros(3, dtype=torch.float64, device=dev))
    timings["offset"] = time.perf_counter() - t
    free_offset = cfg.free_offset or (latent and cfg.latent_free_offset)
    o_total = o_prev + t_off if free_offset else torch.zeros(3, dtype=torch.float64, device=dev)
    o_vec = torch.zeros(PARAM_DIM, dtype=torch.float64, device=dev)
    o_vec[SLICES["transl"]] = o_total
    sup = support_terms(model, surface, support, cfg.support_sigma_m, cfg.floor_softmin_m, cfg.seat_softmin_m)
    if latent:
        obj = _Objective(fwd, surface, sig, None, None, anchor, o_vec, r0, cfg.data_term, cfg.alpha,
                         cfg.robust, cfg.robust_scale_m, caps, cfg.free_space_sigma_m, sup)
    else:
        obj = _Objective(fwd, surface, sig, dist.mean, chol, anchor, o_vec, r0, cfg.data_term, cfg.alpha,
                         cfg.robust, cfg.robust_scale_m, caps, cfg.free_space_sigma_m, sup)
    with torch.no_grad():
        d_before = point_to_surface(V0[r0:], pts, surface)[0].double().mean().item() if K else float("nan")
    pts_rows = _measurement_rows(pts, R, r0, sig, cfg.prior == "sample" and cfg.perturb, seed)
    if latent:
        return _result_to_cpu(_fuse_latent(obj, dist, cfg, X0, state, t_off, pts, pts_rows, S, d_before, o_total,
                                           free_offset, timings, t_start))
    fixed_state = None if cfg.optimise_phenotype else state  # None: recomputed from the phenotype
    X0s, gated = _starting_points(obj, X0, t_off, pts_rows, fixed_state, cfg)

    t = time.perf_counter()
    X, iterations = X0s, 0
    if cfg.method == "sf":
        minv_t = _whitening(dist.precision, PARAM_DIM if cfg.optimise_phenotype else _OPT_DIM)
        X, iterations = _optimise(obj, X0s, minv_t, pts_rows, fixed_state, cfg.prior, cfg.iters)
    timings["optimise"] = time.perf_counter() - t

    t = time.perf_counter()
    X, post, d_after = _final_objective(obj, X, pts, fixed_state, cfg.clamp_limits)
    best = int(torch.argmin(post))
    timings["final"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    dtype = dist.samples.pose.dtype
    return _result_to_cpu(FusionResult(
        samples=vector_to_params(X[r0:]).to(dtype),
        ml=vector_to_params(X[best : best + 1]).to(dtype),
        t_offset=t_off,
        loss=post[r0:].double(),
        ml_loss=float(post[best]),
        ml_source="ml" if (cfg.include_ml and best == 0) else f"sample {best - r0}",
        timings=timings,
        iterations=iterations,
        diagnostics=_diagnostics(cfg, K, S, d_before, gated, d_after, r0, o_total, anchor),
    ))


def _result_to_cpu(result: FusionResult) -> FusionResult:
    """``result`` with its tensors on the CPU, its diagnostics' too (what :func:`fuse` hands back);
    ``result`` itself where they already are."""
    result = to_cpu(result)
    diag = {k: to_cpu(v) for k, v in result.diagnostics.items()}
    if any(diag[k] is not v for k, v in result.diagnostics.items()):
        result = dataclasses.replace(result, diagnostics=diag)
    return result


def posterior_after(dist: PoseDistribution, result: FusionResult) -> PoseDistribution:
    """The distribution after a fusion update: samples and ml replaced by the fused ones (so
    ``uncertainty.vertex_sigma`` gives the updated sigma_mesh), the density kept as the image
    density p(theta, beta | I) (mean, precision). The measurement term is not folded into the
    density: the next :func:`fuse` must be run with *all* measurements so far; it finds the samples'
    image-density anchors and the accumulated offset in ``diagnostics["fusion_state"]`` and starts
    from the fused samples."""
    diag = dict(dist.diagnostics or {})
    hist = list(diag.get("fusion_history", []))
    hist.append({"K": result.diagnostics.get("K"), "t_offset": [float(v) for v in result.t_offset],
                 "ml_loss": result.ml_loss, "ml_source": result.ml_source, "timings": dict(result.timings)})
    diag["fusion_history"] = hist
    if "anchor" in result.diagnostics:
        diag["fusion_state"] = {"anchor": result.diagnostics["anchor"],
                                "t_offset_total": result.diagnostics["t_offset_total"]}
    if "latent_anchor" in result.diagnostics:  # the flow's frame takes the update's free offset
        diag["fusion_state"] = {"latent_anchor": result.diagnostics["latent_anchor"],
                                "t_offset_total": result.diagnostics["t_offset_total"]}
        return dist.with_samples(result.samples, result.ml, diag, latent=result.diagnostics["latent"],
                                 latent_ml=result.diagnostics["latent_ml"], offset=result.diagnostics["latent_offset"])
    return dist.with_samples(result.samples, result.ml, diag)


# ----------------------------------------------------------------------------------------------
# fusion in a latent space (a distribution with encode/decode, e.g. the learned estimator's flow)


def _latent_fusion_state(dist) -> torch.Tensor:
    """Anchor latents (S, D): the image distribution's own z, from an earlier fusion, or the
    samples' latents."""
    st = dist.diagnostics.get("fusion_state") if dist.diagnostics else None
    if st is not None and "latent_anchor" in st and st["latent_anchor"].shape[0] == dist.num_samples:
        return st["latent_anchor"].to(dist.latent.device).double()
    return dist.latent.double()


def _latent_costs(obj: _Objective, dist, z: torch.Tensor, pts_rows: torch.Tensor, state: dict | None,
                  phen: torch.Tensor | None, prior: str) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Objective of every candidate in the latent space (differentiable w.r.t. z).

    z:        (R, D) float64 latents (of the image-frame parameters)
    pts_rows: (R, K, 3) each candidate's measurement points
    state:    rest state of the held phenotypes ``phen`` (R, 6), or None (phenotype optimised: the
              decoded phenotype, rest state recomputed)
    prior:    "density" (1/2 |z|^2 = -log N(z; 0, I) up to its constant, for all) or "sample"
              (rows r0: 1/2 |z - anchor|^2, their own image draw; row 0, the ML candidate, 1/2 |z|^2)
    -> (cost (R,) float64, distances d (R, K) [m], candidates X (R, 69) float64 in the fusion frame)
    """
    p = dist.decode(z)
    x = params_to_vector(p).double() - obj.o_vec
    if phen is not None:
        x = torch.cat([x[:, : SLICES["phenotype"].start], phen], 1)
    q = vector_to_params(x)
    if state is None:
        state = obj.fwd.rest_state(q.phenotype.clamp(0.0, 1.0))
    verts = obj.fwd.vertices(state, q.pose, q.global_orient, q.transl)
    data, d = _surface_cost(obj, verts, pts_rows)
    dens = 0.5 * (z * z).sum(-1)
    if prior == "sample":
        y = z[obj.r0 :] - obj.anchor
        pr = torch.cat([dens[: obj.r0], 0.5 * (y * y).sum(-1)])
    else:
        pr = dens
    return pr + data, d, x


def _fuse_latent(obj: _Objective, dist, cfg: FusionConfig, X0: torch.Tensor, state: dict, t_off: torch.Tensor,
                 pts: torch.Tensor, pts_rows: torch.Tensor, S: int, d_before: float, o_total: torch.Tensor,
                 free_offset: bool, timings: dict, t_start: float) -> FusionResult:
    """:func:`fuse` for a distribution with a latent space: each candidate's latent z is optimised
    under -log N(z; 0, I) (the ML candidate) or 1/2 |z - z_s|^2 (sample s, anchored at its own
    image draw: randomise-then-optimise, as ``prior="sample"`` in parameter space) + the data term
    (+ the free-space term). The start: the candidates' own z (the ML candidate: the stored mode's,
    z = 0 for the flow's own mode), shifted by the global offset: by default (``latent_free_offset``)
    the offset is not charged to the density, the candidates being decode(z) - o (the paper's
    behaviour); otherwise as in parameter space (z of the shifted parameters, at the candidate's
    own fibre, gated by the starting objective). L-BFGS directly on z (the base space is already
    white); a candidate whose objective ends above its start keeps its start. Poses decode within
    the joint limits."""
    r0 = obj.r0
    latent_ml = getattr(dist, "latent_ml", None)
    zml = (torch.zeros(1, dist.latent_dim, dtype=torch.float64, device=dist.latent.device) if latent_ml is None
           else latent_ml.double())
    Z0 = torch.cat([zml, dist.latent.double()], 0) if r0 else dist.latent.double()
    phen = None if cfg.optimise_phenotype else X0[:, SLICES["phenotype"]]
    fixed_state = None if cfg.optimise_phenotype else state
    with torch.no_grad():
        Xd = params_to_vector(dist.decode(Z0)).double()  # the candidates, float64 (image frame)
        gated = None
        Zs = Z0
        if cfg.offset != "none" and not free_offset and bool(t_off.abs().sum() > 0):
            Xs = Xd.clone()
            Xs[:, SLICES["transl"]] -= t_off
            Zshift = dist.encode(vector_to_params(Xs + obj.o_vec), like=Z0)
            if cfg.offset_gate:
                c_shift, _, _ = _latent_costs(obj, dist, Zshift, pts_rows, fixed_state, phen, cfg.prior)
                c_keep, _, _ = _latent_costs(obj, dist, Z0, pts_rows, fixed_state, phen, cfg.prior)
                gated = c_shift <= c_keep
                Zs = torch.where(gated[:, None], Zshift, Z0)
            else:
                Zs = Zshift

    t = time.perf_counter()
    aligned = 0
    if cfg.latent_align and len(pts):
        Zs, aligned = _aligned_starts(obj, dist, Zs, pts, pts_rows, fixed_state, phen, cfg.prior)
    timings["align"] = time.perf_counter() - t

    t = time.perf_counter()
    z = Zs.clone().requires_grad_(True)
    evaluations = 0
    if cfg.method == "sf" and cfg.iters > 0:
        evaluations = _lbfgs_sum(z, cfg.iters, lambda zz: _latent_costs(obj, dist, zz, pts_rows, fixed_state, phen,
                                                                             cfg.prior)[0])
    timings["optimise"] = time.perf_counter() - t

    t = time.perf_counter()
    z = z.detach()
    with torch.no_grad():
        # a candidate whose optimised objective is not finite or above its start keeps its start
        # (the candidates' objectives are separate; L-BFGS steps on their sum)
        c_end, _, _ = _latent_costs(obj, dist, z, pts_rows, fixed_state, phen, cfg.prior)
        c_start, _, _ = _latent_costs(obj, dist, Zs, pts_rows, fixed_state, phen, cfg.prior)
        reverted = ~(torch.isfinite(c_end) & (c_end <= c_start))
        z = torch.where(reverted[:, None], Zs, z)
    polished = 0
    if cfg.method == "sf" and cfg.iters > 0 and cfg.latent_polish > 0 and cfg.latent_polish_iters > 0:
        t_pol = time.perf_counter()
        z, more, polished = _polish(obj, dist, z, pts_rows, fixed_state, phen, cfg)
        evaluations += more
        timings["polish"] = time.perf_counter() - t_pol
        t = time.perf_counter()
    with torch.no_grad():
        post, d_after, X = _latent_costs(obj, dist, z, pts[None].expand(z.shape[0], -1, -1), fixed_state, phen,
                                         "density")
        # with the phenotype held, the returned phenotype is the held one and z the optimised latent;
        # the decoded phenotype of z drifts from it (the flow is very narrow in the phenotype, so
        # re-encoding the held phenotype would move z far): the drift is reported
        drift = (params_to_vector(dist.decode(z)).double()[:, SLICES["phenotype"]] - X[:, SLICES["phenotype"]]).abs().max()
    best = int(torch.argmin(post))
    timings["final"] = time.perf_counter() - t
    timings["total"] = time.perf_counter() - t_start
    dtype = dist.samples.pose.dtype
    diag = _diagnostics(cfg, len(pts), S, d_before, gated, d_after, r0, o_total, obj.anchor)
    del diag["anchor"]
    diag.update({"space": "latent", "latent_anchor": obj.anchor, "latent": z[r0:], "latent_ml": z[best : best + 1],
                 "latent_offset": o_total,
                 "free_space": 0 if obj.free_space is None else int(obj.free_space.shape[0]),
                 "reverted": int(reverted.sum()), "phenotype_drift": float(drift), "aligned": aligned,
                 "polished": polished})
    return FusionResult(
        samples=vector_to_params(X[r0:]).to(dtype),
        ml=vector_to_params(X[best : best + 1]).to(dtype),
        t_offset=t_off,
        loss=post[r0:].double(),
        ml_loss=float(post[best]),
        ml_source="ml" if (r0 and best == 0) else f"sample {best - r0}",
        timings=timings,
        iterations=evaluations,
        diagnostics=diag,
    )


def _lbfgs_sum(z: torch.Tensor, iters: int, costs) -> int:
    """One ``torch.optim.LBFGS.step`` (strong Wolfe, lr 1, history 10, ``max_iter=iters``) on ``z``
    (R, D, requires grad; updated in place: whitened parameters or latents) under the sum of
    ``costs(z)`` (R,): the candidates' objectives are separate, the line search is shared. Returns
    the objective evaluations."""
    opt = torch.optim.LBFGS([z], lr=1.0, max_iter=int(iters), history_size=10, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-6, tolerance_change=1e-10)
    evaluations = 0

    def closure():  # the zero-argument callable torch.optim.LBFGS.step needs
        nonlocal evaluations
        evaluations += 1
        opt.zero_grad()
        total = costs(z).sum()
        total.backward()
        return total

    opt.step(closure)
    return evaluations


def _aligned_starts(obj: _Objective, dist, Zs: torch.Tensor, pts: torch.Tensor, pts_rows: torch.Tensor,
                    state: dict | None, phen: torch.Tensor | None, prior: str) -> tuple[torch.Tensor, int]:
    """``FusionConfig.latent_align``: each candidate's start latent Zs (R, D) replaced by that of its
    yaw + translation alignment onto the points (:func:`pipeline.estimation.registration.align_yaw`,
    in the fusion frame) where the aligned start has the lower objective (its latent prior pays for
    the move). Returns (the starts (R, D), how many were replaced)."""
    from pipeline.estimation.registration import align_yaw, apply_alignment

    with torch.no_grad():
        X = params_to_vector(dist.decode(Zs)).double() - obj.o_vec  # (R, 69) the fusion frame
        q = vector_to_params(X if phen is None else torch.cat([X[:, : SLICES["phenotype"].start], phen], 1))
        st = state if state is not None else obj.fwd.rest_state(q.phenotype.clamp(0.0, 1.0))
        verts = obj.fwd.vertices(st, q.pose, q.global_orient, q.transl)
        al = align_yaw(verts, pts)
        moved = params_to_vector(apply_alignment(vector_to_params(X), al.rotation, al.translation)).double()
        Za = dist.encode(vector_to_params(moved + obj.o_vec), like=Zs).double()
        c_a, _, _ = _latent_costs(obj, dist, Za, pts_rows, state, phen, prior)
        c_0, _, _ = _latent_costs(obj, dist, Zs, pts_rows, state, phen, prior)
        keep = torch.isfinite(c_a) & torch.isfinite(Za).all(1) & (c_a < c_0)
    return torch.where(keep[:, None], Za, Zs), int(keep.sum())


def _polish(obj: _Objective, dist, z: torch.Tensor, pts_rows: torch.Tensor, state: dict | None,
            phen: torch.Tensor | None, cfg: FusionConfig) -> tuple[torch.Tensor, int, int]:
    """``FusionConfig.latent_polish``: the M candidates with the lowest objective after the shared
    optimisation, optimised ``latent_polish_iters`` L-BFGS iterations more on their own (their own
    prior rows and measurement draws); a candidate whose objective would rise keeps its latent.
    Returns (the latents (R, D), objective evaluations, M)."""
    with torch.no_grad():
        c, _, _ = _latent_costs(obj, dist, z, pts_rows, state, phen, cfg.prior)
    c = torch.where(torch.isfinite(c), c, torch.full_like(c, float("inf")))
    top = torch.sort(torch.argsort(c, stable=True)[: min(int(cfg.latent_polish), z.shape[0])]).values
    r0 = 1 if (obj.r0 and bool((top == 0).any())) else 0  # the ML row, if kept, stays first
    sub = dataclasses.replace(obj, anchor=obj.anchor[top[r0:] - obj.r0], r0=r0)
    st = None if state is None else {k: v[top] for k, v in state.items()}
    ph = None if phen is None else phen[top]
    rows = pts_rows[top]
    z0 = z[top]
    zt = z0.clone().requires_grad_(True)
    evaluations = _lbfgs_sum(zt, cfg.latent_polish_iters, lambda zz: _latent_costs(sub, dist, zz, rows, st, ph,
                                                                                       cfg.prior)[0])
    with torch.no_grad():
        zt = zt.detach()
        c_end, _, _ = _latent_costs(sub, dist, zt, rows, st, ph, cfg.prior)
        c_start, _, _ = _latent_costs(sub, dist, z0, rows, st, ph, cfg.prior)
        keep = torch.isfinite(c_end) & (c_end <= c_start)
        out = z.clone()
        out[top] = torch.where(keep[:, None], zt, z0)
    return out, evaluations, int(top.numel())


def closest_sample(
    model: BodyModel, dist: PoseDistribution, measurements: SurfacePoints, surface: DownsampledSurface | None = None,
    return_index: bool = False,
):
    """The paper's CS baseline: the sample whose (coarse) surface is closest to the measurements
    (mean point-to-surface distance over them), without offset or optimisation. BodyParams (1),
    on the CPU (computed on ``model.device``)."""
    dist = to_device(dist, model.device)
    surface = surface or downsampled_surface()
    fwd = surface_forward(model, surface)
    pts = _as_points(measurements, torch.float32, model.device)
    with torch.no_grad():
        # the samples' surfaces as fusion poses them (rows 1: of its candidates [ml, samples], so
        # that a CS row and an SF row of the same posterior share one forward)
        X0, r0 = _candidates(dist, include_ml=True)
        V = _rest_and_vertices(fwd, X0)[1][r0:]
        d, _ = point_to_surface(V, pts, surface)
        m = d.double().mean(1)
        # a sample whose surface is not finite is never the closest (argmin would pick a NaN)
        finite = torch.isfinite(m)
        if not bool(finite.any()):
            raise ValueError(f"closest_sample: none of the {len(m)} samples has a finite surface")
        i = int(torch.argmin(torch.where(finite, m, torch.full_like(m, math.inf))))
    best = to_cpu(dist.samples.index(i))
    return (best, i) if return_index else best
