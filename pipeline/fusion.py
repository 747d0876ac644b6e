"""Sensor fusion of sparse body-surface measurements into a pose distribution (paper Sec. "Sensor
Fusion", eq. 11-14), and the closest-sample (CS) baseline.

    t_offset = E_{(theta, beta) ~ p(.|I)} [ 1/K sum_k (w_k - m_k) ],  w_k = argmin_v |v - m_k|     (11-12)
    theta*   = argmin_theta L                                                                      (13)
    L        = -log p(theta, beta | I) + data(theta)                                               (14)

Design (docs/estimator.md, "Sensor fusion", has the reasoning and the measured numbers):

* **Global offset** (:func:`global_offset`): eq. 11-12 taken as a fixed point. ``iters=1`` and
  ``nearest="vertex"`` is the paper's single step; the default iterates it (translation-only ICP
  over all samples and measurements at once, nearest *surface* points, a point-to-plane /
  point-to-point blend), so a body translated by a known vector is recovered to < 1 mm instead of
  only its normal components. The samples are then shifted by ``-t_offset`` so they meet the
  measurements.
* **Local optimisation** (:func:`fuse`): every sample (and the image's ML pose, as one extra
  candidate) is optimised in one batched torch graph. The data term uses the distance from each
  measurement to the sample's down-sampled surface (``pipeline.surface_distance``).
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
  The translation's density is evaluated before the shift by ``t_offset`` (the offset corrects the
  camera's depth ambiguity and is not charged to the density, as in the paper, whose ProHMR density
  has no translation).
* **Parameters**: pose, global orientation and translation (63 numbers) by default; the phenotype
  is held at each sample's value (``optimise_phenotype=True`` optimises all 69). Reason: sparse
  points barely identify 6 shape numbers (their spread is already covered by the samples and the
  offset absorbs the size/depth ambiguity), and a phenotype step re-evaluates Anny's 136 blend
  shapes and rest frames each iteration, several times the whole budget below.
* **Speed**: the posed coarse surface is computed by a reduced, exact re-implementation of Anny's
  forward for the kept vertices only: the rest state (blend shapes, rest frames, identity-pose
  transforms) once per call without gradient, then per step 19 joint rotations about their
  reference-pose heads and a 20-bone linear blend skinning of the ~2,000 kept vertices (bones that
  are not posed move with their nearest posed ancestor, so their weights merge). The optimiser is
  L-BFGS (strong Wolfe, lr 1) on whitened coordinates ``z = L^T (x - x_0)`` (``P = L L^T``), where
  the density term is ``1/2 |z|^2`` and the problem is well conditioned.

Measurements are world points (``SurfacePoints``); nothing here imports Blender.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import torch

from pipeline import skeleton
from pipeline.body_model import BodyModel, BodyParams, stack_params
from pipeline.measurements import SurfacePoints
from pipeline.pose_distribution import PARAM_DIM, SLICES, PoseDistribution, params_to_vector, vector_to_params
from pipeline.rotations import axis_angle_to_matrix, euler_xyz_to_matrix
from pipeline.surface_distance import DownsampledSurface, downsampled_surface, nearest_vertex, point_to_surface

DATA_TERMS = ("gaussian", "paper")
PRIORS = ("sample", "density")
_OPT_DIM = SLICES["phenotype"].start  # 63: pose, global_orient, transl


# ----------------------------------------------------------------------------------------------
# the posed coarse surface, fast


class SurfaceForward:
    """Posed kept vertices of the down-sampled surface, exactly as ``BodyModel`` would give them
    (``model(params).vertices[:, surface.vertex_index]``), at a fraction of the cost.

    ``rest_state(phenotype)`` -> per-sample constants (differentiable w.r.t. the phenotype);
    ``vertices(state, pose, global_orient, transl)`` -> (S, n, 3) world vertices (float32 by default).
    """

    def __init__(self, model: BodyModel, surface: DownsampledSurface | None = None, dtype=torch.float32):
        self.model = model
        self.surface = surface or downsampled_surface()
        self.dtype = dtype
        a = model._anny
        self._anny = a
        self._vi = torch.as_tensor(self.surface.vertex_index, dtype=torch.long)
        parents = [int(p) for p in a.bone_parents]
        self._parents = torch.tensor([0] + parents[1:], dtype=torch.long)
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
        self._eff = torch.tensor(eff, dtype=torch.long)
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
        self._posed = torch.tensor(posed, dtype=torch.long)
        # ancestors (inclusive) matrix for the reference-pose heads: w_c = sum_{b in path} q_off_b
        anc = torch.zeros(nb, nb, dtype=a.template_vertices.dtype)
        for c in range(nb):
            b = c
            while True:
                anc[c, b] = 1.0
                if b == 0:
                    break
                b = parents[b]
        self._anc = anc
        w_idx = a.vertex_bone_indices[self._vi].long()  # (n, 9)
        w = a.vertex_bone_weights[self._vi]  # (n, 9)
        nz = w > 0
        self._pair_vertex = torch.arange(len(self._vi))[:, None].expand_as(w_idx)[nz]  # (P,) kept vertex
        self._pair_bone = w_idx[nz]  # (P,) bone
        self._pair_w = w[nz]  # (P,) weight
        # flat slot of each pair in u (n, nodes): vertex * nodes + effective bone
        self._pair_slot = self._pair_vertex * (1 + len(posed)) + self._eff[self._pair_bone]
        self._tmpl = a.template_vertices[self._vi]  # (n, 3)
        C = a.blendshapes.shape[0]
        self._bs = a.blendshapes[:, self._vi].reshape(C, -1)  # (C, n * 3)

    @property
    def num_nodes(self) -> int:
        return 1 + len(self._posed)

    def rest_state(self, phenotype: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-sample constants of the skinning for phenotypes (S, 6)."""
        a = self._anny
        dt = a.template_vertices.dtype
        S = phenotype.shape[0]
        _, ph, lc, fa = a.get_tensor_inputs(None, phenotype.to(dt), None, None)
        coeffs = a._get_phenotype_blendshape_coefficients(ph, lc, fa)  # (S, C)
        n = self._tmpl.shape[0]
        rest_v = self._tmpl[None] + (coeffs @ self._bs).reshape(S, n, 3)  # (S, n, 3)
        h = a.template_bone_heads[None] + torch.einsum("cbd,sc->sbd", a.bone_heads_blendshapes, coeffs)
        if a.bone_orientation == "cached" and a.rest_orientation_refiner is None:
            import roma

            M = a.bone_template_orientation_matrices[None] + torch.einsum(
                "sa,akij->skij", coeffs, a.bone_orientation_blendshapes
            )
            R = roma.special_procrustes(M)
            if a.root_identity_orientation:
                R = torch.cat([torch.eye(3, dtype=dt).expand(S, 1, 3, 3), R[:, 1:]], 1)
        else:  # other rig variants: Anny's own rest model (slower, same result)
            rm = a.get_rest_model(coeffs)
            R, h = rm["rest_bone_poses"][..., :3, :3], rm["rest_bone_poses"][..., :3, 3]
        U = a.reference_bone_orientations.to(dt)  # (nb, 3, 3), constant
        par = self._parents
        # identity-pose ("reference") bone poses W0_c = [U_c | w_c], w_c = sum over the path of
        # A_p (h_c - h_p) with A_p = U_p R_p^T (A_root = I); see anny.utils.kinematics.forward_kinematic
        A = U[None] @ R.transpose(-1, -2)
        A = torch.cat([torch.eye(3, dtype=dt).expand(S, 1, 3, 3), A[:, 1:]], 1)
        q_off = (A[:, par] @ (h - h[:, par])[..., None])[..., 0]  # (S, nb, 3)
        w_ref = torch.einsum("cb,sbd->scd", self._anc, q_off)  # (S, nb, 3)
        # T0_c = W0_c P_c^-1 = [U_c R_c^T | w_c - U_c R_c^T h_c]
        G = U[None] @ R.transpose(-1, -2)
        t0 = w_ref - (G @ h[..., None])[..., 0]
        # per (kept vertex, bone) pair with a weight: w T0_j v_rest, summed onto the effective bones
        pv, pb = self._pair_vertex, self._pair_bone
        pj = (G[:, pb] @ rest_v[:, pv, :, None])[..., 0] + t0[:, pb]  # (S, P, 3)
        wj = self._pair_w[None, :, None].expand(S, -1, 1)
        vals = torch.cat([pj * wj, wj], -1)  # (S, P, 4)
        u = torch.zeros(S, n * self.num_nodes, 4, dtype=dt).index_add(1, self._pair_slot, vals)
        u = u.reshape(S, n, self.num_nodes, 4)
        heads = w_ref[:, self._posed]  # (S, 19, 3) reference-pose heads of the posed joints
        return {"u": u.to(self.dtype), "heads": heads.to(self.dtype)}

    def vertices(self, state: dict, pose: torch.Tensor, global_orient: torch.Tensor, transl: torch.Tensor) -> torch.Tensor:
        """(S, n, 3) world positions of the kept vertices."""
        dt = self.dtype
        S = pose.shape[0]
        D = euler_xyz_to_matrix(pose.to(dt))  # (S, 19, 3, 3)
        heads = state["heads"]
        t_local = heads - (D @ heads[..., None])[..., 0]  # rotation of joint a about its head
        eye = torch.eye(3, dtype=dt).expand(S, 3, 3)
        Zr = [eye] + [None] * len(self._order)
        Zt = [torch.zeros(S, 3, dtype=dt)] + [None] * len(self._order)
        for i in self._order:  # Z_a = Z_parent [D_a | h_a - D_a h_a]
            p = self._eff_parent[i]
            Zr[i] = Zr[p] @ D[:, i - 1]
            Zt[i] = (Zr[p] @ t_local[:, i - 1, :, None])[..., 0] + Zt[p]
        Z = torch.cat([torch.stack(Zr, 1), torch.stack(Zt, 1)[..., None]], -1)  # (S, 20, 3, 4)
        u = state["u"]  # (S, n, 20, 4)
        n = u.shape[1]
        v = torch.bmm(u.reshape(S, n, -1), Z.permute(0, 1, 3, 2).reshape(S, -1, 3))  # (S, n, 3)
        R_p = axis_angle_to_matrix(global_orient.to(dt))
        return v @ R_p.transpose(-1, -2) + transl.to(dt)[:, None, :]

    def __call__(self, params: BodyParams) -> torch.Tensor:
        state = self.rest_state(params.phenotype)
        return self.vertices(state, params.pose, params.global_orient, params.transl)
