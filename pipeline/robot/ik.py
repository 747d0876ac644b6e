"""Inverse kinematics for the two placement steps (camera, touch). numpy/scipy only.

Every solver returns an explicit result: ``success`` False comes with a ``reason`` ("out of
reach: ...", "joint limits: ...", "collision: arm_flex_link with human ...") and the best attempt
in ``state`` (NOT a valid pose). See docs/robot.md for the joints each step may move.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Iterable, Mapping, Sequence

import numpy as np
from scipy.optimize import brentq

from pipeline.robot.collision import Obstacles, check, check_batch
from pipeline.robot.kinematics import BASE_DOFS, Robot, RobotState
from pipeline.robot.urdf import RobotError

POS_TOL_M = 0.005
ANG_TOL_RAD = math.radians(0.5)
CAMERA_CLEARANCE_M = 0.02  # no obstacle point may lie this close to the optical centre
ORIENT_WEIGHT = 0.2  # [m / rad]: weight of the approach-axis residual in the touch solve
CONE_WEIGHT = 0.1  # [m / rad]: weight of the (secondary) approach-axis residual in the cone solve
APPROACH_CONE_RAD = 0.6  # default touch approach cone (~34 deg)


@dataclasses.dataclass(frozen=True)
class IKResult:
    """success; state (the solution, or the best attempt when success is False); reason ("" on
    success); position_error_m and angle_error_rad of ``state`` w.r.t. the request; approach: for
    the touch step, the palm's approach axis in the world at ``state`` (unit (3,); within the
    approach cone of the requested one -- the direction the palm then moves), None for the camera.
    """

    success: bool
    state: RobotState
    reason: str
    position_error_m: float
    angle_error_rad: float
    approach: np.ndarray | None = None

    def __bool__(self) -> bool:
        return self.success


def _wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


def _angle(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Angle between (..., 3) vectors [rad], robust near 0."""
    u = u / np.linalg.norm(u, axis=-1, keepdims=True)
    v = v / np.linalg.norm(v, axis=-1, keepdims=True)
    return np.arctan2(np.linalg.norm(np.cross(u, v), axis=-1), np.sum(u * v, -1))


def _collision_reason(robot: Robot, state: RobotState, obstacles, margin, ignore) -> str | None:
    cols = check(robot, state, obstacles, margin=margin, ignore=ignore)
    if not cols:
        return None
    c = cols[0]
    if c.other.startswith("self:"):
        return f"self-collision: {c.link} with {c.other[5:]} (depth {c.depth:.3f} m)"
    return f"collision: {c.link} with {c.other} (depth {c.depth:.3f} m, margin {margin} m)"


def _camera_clear(eye: np.ndarray, obstacles: Obstacles | None) -> str | None:
    if obstacles is None or not len(obstacles):
        return None
    idx = obstacles.indices_within(eye, CAMERA_CLEARANCE_M)
    if not len(idx):
        return None
    return f"collision: camera optical centre within {CAMERA_CLEARANCE_M} m of {obstacles.names[obstacles.labels[idx[0]]]}"


# --------------------------------------------------------------------------------------------
# camera step
# --------------------------------------------------------------------------------------------
def camera_ik(
    robot: Robot,
    eye: Sequence[float],
    target: Sequence[float],
    obstacles: Obstacles | None = None,
    arm: Mapping[str, float] | None = None,
    seed_yaw: float | None = None,
    margin: float = 0.01,
    ignore: Mapping[str, Iterable[str]] | None = None,
    pan_step_rad: float = 0.35,
) -> IKResult:
    """Place the head camera's optical centre at ``eye`` (3,) with its optical axis through
    ``target`` (3,) (no roll: the camera's x axis stays horizontal).

    Moves base x, y, yaw, the lift joint (robot.yaml ik.camera.lift_joint; the torso follows as a
    mimic joint), head pan and tilt. The other joints are held at ``arm`` (default: the stow pose;
    the lift value in it is overridden). The base faces the target (pan 0) unless ``seed_yaw``
    [rad] asks for another base yaw; if that pose collides, other pans within the limits are
    tried, nearest first. Eye heights outside what the lift and tilt allow fail "out of reach".
    """
    cfg = robot.config
    lift_j, pan_j, tilt_j = cfg.camera_lift_joint, cfg.camera_pan_joint, cfg.camera_tilt_joint
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    base_state = robot.stow_state()
    if arm is not None:
        base_state = robot.normalize(base_state.with_(**{robot.resolve(k): v for k, v in arm.items()}))
    d = target - eye
    if np.linalg.norm(d) < 1e-6:
        return IKResult(False, base_state, "eye and target coincide", math.inf, math.inf)
    psi = math.atan2(d[1], d[0])
    pitch = math.atan2(d[2], math.hypot(d[0], d[1]))
    cam = cfg.camera_link

    def cam_T(state):
        return robot.fk(state, [cam])[cam]

    def pitch_of(q_tilt):
        T = cam_T(base_state.with_(**{tilt_j: q_tilt, pan_j: 0.0, lift_j: robot.limits[lift_j][0]}))
        return math.asin(max(-1.0, min(1.0, T[2, 2])))

    tlo, thi = robot.limits[tilt_j]
    flo, fhi = pitch_of(tlo), pitch_of(thi)
    if not (min(flo, fhi) - 1e-12 <= pitch <= max(flo, fhi) + 1e-12):
        return IKResult(
            False, base_state,
            f"out of reach: looking {math.degrees(pitch):.1f} deg {'up' if pitch > 0 else 'down'} needs {tilt_j} "
            f"outside [{tlo}, {thi}] (camera pitch {math.degrees(min(flo, fhi)):.1f} to {math.degrees(max(flo, fhi)):.1f} deg)",
            math.inf, math.inf,
        )
    if abs(flo - pitch) < 1e-12:
        q_tilt = tlo
    elif abs(fhi - pitch) < 1e-12:
        q_tilt = thi
    else:
        q_tilt = brentq(lambda q: pitch_of(q) - pitch, tlo, thi, xtol=1e-13)

    llo, lhi = robot.limits[lift_j]
    z_lo = cam_T(base_state.with_(**{tilt_j: q_tilt, pan_j: 0.0, lift_j: llo}))[2, 3]
    z_hi = cam_T(base_state.with_(**{tilt_j: q_tilt, pan_j: 0.0, lift_j: lhi}))[2, 3]
    lift = llo + (eye[2] - z_lo) / (z_hi - z_lo) * (lhi - llo)
    if not (llo - 1e-9 <= lift <= lhi + 1e-9):
        return IKResult(
            False, base_state,
            f"out of reach: eye height {eye[2]:.3f} m needs {lift_j}={lift:.3f} outside [{llo}, {lhi}] "
            f"(eye heights {min(z_lo, z_hi):.3f}-{max(z_lo, z_hi):.3f} m when looking {math.degrees(pitch):.1f} deg)",
            math.inf, math.inf,
        )
    lift = min(max(lift, llo), lhi)

    plo, phi_ = robot.limits[pan_j]

    def azimuth(pan):
        T = cam_T(base_state.with_(**{tilt_j: q_tilt, pan_j: pan, lift_j: lift}))
        return math.atan2(T[1, 2], T[0, 2]), T

    a0, _ = azimuth(0.0 if plo <= 0.0 <= phi_ else plo)
    p0 = 0.0 if seed_yaw is None else float(_wrap(psi - a0 - seed_yaw))
    if seed_yaw is not None and not (plo <= p0 <= phi_):
        alt = [p for p in (p0 - 2 * math.pi, p0 + 2 * math.pi) if plo <= p <= phi_]
        p0 = alt[0] if alt else min(max(p0, plo), phi_)
    p0 = min(max(p0, plo), phi_)
    cands = [p0] + sorted(
        [p for p in np.arange(plo, phi_ + 1e-9, pan_step_rad).tolist() + [plo, phi_] if abs(p - p0) > 1e-6],
        key=lambda p: (abs(p - p0), p),
    )
    first_fail = None
    best = None
    clear = _camera_clear(eye, obstacles)  # the eye's clearance does not depend on the pan

    def candidate(pan):
        """(state, position error, angle error, why it cannot be used before collisions or None)."""
        a, Tb = azimuth(pan)
        yaw = float(_wrap(psi - a))
        c, s = math.cos(yaw), math.sin(yaw)
        ex, ey = Tb[0, 3], Tb[1, 3]
        bx, by = eye[0] - (c * ex - s * ey), eye[1] - (s * ex + c * ey)
        st = robot.normalize(RobotState((bx, by, yaw), {**base_state.joints, lift_j: lift, pan_j: pan, tilt_j: q_tilt}))
        st, perr, aerr = _refine_camera(robot, st, eye, target, (lift_j, tilt_j))
        if perr > POS_TOL_M or aerr > ANG_TOL_RAD:
            return st, perr, aerr, f"out of reach: no exact camera pose (error {perr * 1000:.1f} mm, {math.degrees(aerr):.2f} deg)"
        viol = robot.limit_violations(st, tol=1e-7)
        return st, perr, aerr, ("joint limits: " + "; ".join(viol)) if viol else None

    # the pans in order: the first alone (it is often free), then the rest with one batched
    # collision test (each state's verdict is its own: the first free one is the one a pan-by-pan
    # loop would return)
    for chunk in (cands[:1], cands[1:]):
        if not chunk:
            continue
        evaluated = [candidate(pan) for pan in chunk]
        usable = [i for i, e in enumerate(evaluated) if e[3] is None]
        hits = np.ones(len(evaluated), bool)
        if clear is None and usable:
            Q = np.stack([robot.q_vector(evaluated[i][0]) for i in usable])
            hits[usable] = check_batch(robot, Q, obstacles, margin, ignore)
        for i, (st, perr, aerr, why) in enumerate(evaluated):
            if best is None or perr + aerr < best[1] + best[2]:
                best = (st, perr, aerr)
            if why is None and not hits[i]:
                return IKResult(True, st, "", perr, aerr)
            # the reason is spelled out for the first failure only (the one the result reports)
            first_fail = first_fail or why or clear or _collision_reason(robot, st, obstacles, margin, ignore)
    st, perr, aerr = best
    return IKResult(False, st, f"{first_fail} (tried {len(cands)} base yaws)", perr, aerr)


def _camera_errors(robot, state, eye, target):
    T = robot.world_from_camera(state)
    return float(np.linalg.norm(T[:3, 3] - eye)), float(_angle(T[:3, 2], target - T[:3, 3]))


def _refine_camera(robot, st, eye, target, joints, iters: int = 8):
    """Gauss-Newton polish of (base x, y, yaw, lift, tilt) -- a no-op for the HSR where the
    closed-form seed is exact; it absorbs small non-idealities of a swapped-in URDF."""
    perr, aerr = _camera_errors(robot, st, eye, target)
    if perr < 1e-7 and aerr < 1e-7:
        return st, perr, aerr
    names = list(BASE_DOFS) + list(joints)

    def resid(s):
        T = robot.world_from_camera(s)
        d = target - T[:3, 3]
        d /= np.linalg.norm(d)
        return np.concatenate([T[:3, 3] - eye, 0.3 * (T[:3, 2] - d)])

    for _ in range(iters):
        r = resid(st)
        J = np.zeros((6, len(names)))
        for k, n in enumerate(names):
            h = 1e-6
            J[:, k] = (resid(st.with_(**{n: st.value(n) + h})) - r) / h
        dx = np.linalg.lstsq(J, -r, rcond=None)[0]
        st = robot.normalize(st.with_(**{n: st.value(n) + dx[k] for k, n in enumerate(names)}))
        if np.linalg.norm(dx) < 1e-10:
            break
    perr, aerr = _camera_errors(robot, st, eye, target)
    return st, perr, aerr


# --------------------------------------------------------------------------------------------
# touch step: batched damped least squares on the palm pose
# --------------------------------------------------------------------------------------------
class _PalmChain:
    """Batched palm pose and Jacobian w.r.t. a set of free dofs."""

    def __init__(self, robot: Robot, free: Sequence[str]):
        self.robot = robot
        self.link = robot.config.palm_link
        self.free = [robot.resolve(f) for f in free]
        self.idx = np.array([robot.dof_names.index(f) for f in self.free])
        self.axis_local = robot.approach_axis_local
        self._links = (self.link,)
        # chain joints from the root to the palm
        chain = []
        ln = self.link
        while ln != robot.root:
            j = robot._parent_joint[ln]
            chain.append(j)
            ln = j.parent
        self.chain = [j for j in reversed(chain) if j.movable]
        self.cols = []  # (joint, free column, factor)
        for j in self.chain:
            master, factor = j.name, 1.0
            if j.name in robot.mimic:
                master, factor = robot.mimic[j.name].joint, robot.mimic[j.name].multiplier
            if master in self.free:
                self.cols.append((j, self.free.index(master), factor))

    def evaluate(self, Q: np.ndarray):
        """Palm position (M, 3), approach axis (M, 3), and Jacobians d pos / d free (M, 3, k),
        d axis / d free (M, 3, k)."""
        links, frames = self.robot.fk_batch(Q, self._links, joint_frames=True)
        T = links[self.link]
        p = T[:, :3, 3]
        z = T[:, :3, :3] @ self.axis_local
        M, k = len(Q), len(self.free)
        Jp = np.zeros((M, 3, k))
        Jz = np.zeros((M, 3, k))
        for name in BASE_DOFS[:2]:  # x, y
            if name in self.free:
                Jp[:, BASE_DOFS.index(name), self.free.index(name)] = 1.0
        if "base_yaw" in self.free:
            c = self.free.index("base_yaw")
            w = np.array([0.0, 0.0, 1.0])
            o = np.c_[Q[:, 0], Q[:, 1], np.zeros(M)]
            Jp[:, :, c] = _cross(w, p - o)
            Jz[:, :, c] = _cross(w, z)
        for j, c, f in self.cols:
            F = frames[j.name]
            w = F[:, :3, :3] @ j.axis
            if j.type == "prismatic":
                Jp[:, :, c] += f * w
            else:
                Jp[:, :, c] += f * _cross(w, p - F[:, :3, 3])
                Jz[:, :, c] += f * _cross(w, z)
        return p, z, Jp, Jz


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross(a, b)`` of (..., 3) arrays (broadcast), the same products and differences
    (bit-identical) without its axis bookkeeping, which dominates for the IK's small arrays."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], -1)


def _spd_solve(H: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Solve H x = g for M small symmetric positive definite systems: H (M, k, k), g (M, k).
    A Cholesky factorisation vectorised over M (faster than numpy's batched LAPACK for tiny k)."""
    M, k, _ = H.shape
    L = np.zeros_like(H)
    for j in range(k):
        s = H[:, j, j] - np.einsum("mk,mk->m", L[:, j, :j], L[:, j, :j])
        L[:, j, j] = np.sqrt(np.maximum(s, 1e-300))
        if j + 1 < k:
            L[:, j + 1:, j] = (H[:, j + 1:, j] - np.einsum("mik,mk->mi", L[:, j + 1:, :j], L[:, j, :j])) / L[:, j, j][:, None]
    y = np.zeros_like(g)
    for j in range(k):
        y[:, j] = (g[:, j] - np.einsum("mk,mk->m", L[:, j, :j], y[:, :j])) / L[:, j, j]
    x = np.zeros_like(g)
    for j in reversed(range(k)):
        x[:, j] = (y[:, j] - np.einsum("mk,mk->m", L[:, j + 1:, j], x[:, j + 1:])) / L[:, j, j]
    return x


def _solve_palm(chain: _PalmChain, Q0, p_t, a_t, lower, upper, iters=80, lam0=0.05, ray=0.0,
                weight=ORIENT_WEIGHT):
    """Levenberg-Marquardt (damped least squares) for M problems at once, with box limits
    (projected). Residual: (palm + ray * axis - p_t, weight * (axis - a_t)). ``ray`` 0: the palm
    centre at p_t; ``ray`` = the standoff: the palm's own ray through p_t (the touched point).
    Returns Q (M, dof), position error |palm + ray * axis - p_t| (M,), angle to a_t (M,)."""
    Q = np.array(Q0, dtype=np.float64)
    idx = chain.idx
    k = len(idx)
    Q[:, idx] = np.clip(Q[:, idx], lower, upper)

    def resid(Qs, pt, at):
        p, z, Jp, Jz = chain.evaluate(Qs)
        if ray:
            p, Jp = p + ray * z, Jp + ray * Jz
        r = np.concatenate([p - pt, weight * (z - at)], 1)
        J = np.concatenate([Jp, weight * Jz], 1)
        return r, J

    r, J = resid(Q, p_t, a_t)
    cost = np.einsum("mi,mi->m", r, r)
    lam = np.full(len(Q), lam0)
    active = np.arange(len(Q))
    eye_k = np.eye(k)
    history = [cost.copy()]
    for it in range(iters):
        keep = (cost[active] > 1e-12) & (lam[active] < 1e4)
        if it >= 10:  # stagnating above the tolerance: a local minimum or an unreachable target
            keep &= ~((cost[active] > 0.98 * history[-10][active]) & (cost[active] > 1e-8))
        act = active[keep]
        if len(act) == 0:
            break
        Ja, ra = J[act], r[act]
        Jt = Ja.transpose(0, 2, 1)
        H = Jt @ Ja + (lam[act] ** 2)[:, None, None] * eye_k
        g = (Jt @ ra[..., None])[..., 0]
        dq = -_spd_solve(H, g)
        n = np.linalg.norm(dq, axis=1, keepdims=True)
        dq *= np.minimum(1.0, 0.5 / np.maximum(n, 1e-12))
        Qn = Q[act].copy()
        Qn[:, idx] = np.clip(Qn[:, idx] + dq, lower, upper)
        rn, Jn = resid(Qn, p_t[act], a_t[act])
        cn = np.einsum("mi,mi->m", rn, rn)
        ok = cn < cost[act]
        acc = act[ok]
        Q[acc], r[acc], J[acc], cost[acc] = Qn[ok], rn[ok], Jn[ok], cn[ok]
        lam[acc] = np.maximum(lam[acc] * 0.3, 1e-6)
        lam[act[~ok]] *= 5.0
        active = act
        history.append(cost.copy())
    p, z, _, _ = chain.evaluate(Q)
    return Q, np.linalg.norm(p + ray * z - p_t, axis=1), _angle(z, a_t)


# deterministic restarts for an HSR-like arm (values for arm_flex, arm_roll, wrist_flex, wrist_roll;
# joints a robot lacks or that are not free are left at the start value)
_SEEDS = (
    {},
    {"arm_flex_joint": -0.6, "arm_roll_joint": 0.0, "wrist_flex_joint": -1.0, "wrist_roll_joint": 0.0},
    {"arm_flex_joint": -1.3, "arm_roll_joint": 0.0, "wrist_flex_joint": -0.3, "wrist_roll_joint": 0.0},
    {"arm_flex_joint": -2.1, "arm_roll_joint": 0.0, "wrist_flex_joint": 0.5, "wrist_roll_joint": 0.0},
    {"arm_flex_joint": -1.0, "arm_roll_joint": 1.57, "wrist_flex_joint": -0.8, "wrist_roll_joint": 0.0},
    {"arm_flex_joint": -1.0, "arm_roll_joint": -1.57, "wrist_flex_joint": -0.8, "wrist_roll_joint": 0.0},
)


def _select(robot, Q, conv, order, obstacles, margin, ignore, reasons):
    """For each target (row of Q (N, C, dof)) the first candidate in ``order`` (N, C) that is
    ``conv`` and collision-free. Returns success (N,), chosen (N,) (-1: none), first_col (N,)
    (the first collision found among the converged candidates, with ``reasons``)."""
    N, C = conv.shape
    success = np.zeros(N, bool)
    chosen = np.full(N, -1)
    first_col = [None] * N
    pending = np.nonzero(conv.any(1))[0]
    for rank in range(C):
        if len(pending) == 0:
            break
        s_idx = order[pending, rank]
        ok_rank = conv[pending, s_idx]
        pending, s_idx = pending[ok_rank], s_idx[ok_rank]
        if len(pending) == 0:
            break
        Qc = Q[pending, s_idx]
        if reasons:
            col, det = check_batch(robot, Qc, obstacles, margin, ignore, details=True)
            for i, c in det:
                t = pending[i]
                if first_col[t] is None:
                    first_col[t] = c
        else:
            col = check_batch(robot, Qc, obstacles, margin, ignore)
        free_ok = ~col
        success[pending[free_ok]] = True
        chosen[pending[free_ok]] = s_idx[free_ok]
        pending = pending[col]
    return success, chosen, first_col


def _solve_cone(chain, Q0, points, app, lower, upper, standoff_m):
    """The palm's ray through ``points`` at ``standoff_m``, its axis as close to ``app`` as the arm
    allows: a solve with the angle as a soft secondary term (CONE_WEIGHT), then a polish of the
    position alone (the free joints outnumber the 3 ray constraints, so the angle barely moves)."""
    Q, _, _ = _solve_palm(chain, Q0, points, app, lower, upper, ray=standoff_m, weight=CONE_WEIGHT)
    return _solve_palm(chain, Q, points, app, lower, upper, ray=standoff_m, weight=0.0)


def _touch_batch(robot, start, points, approaches, obstacles, standoff_m, free_joints, margin, ignore,
                 pos_tol, ang_tol, reasons: bool, cone: float = 0.0):
    points = np.atleast_2d(np.asarray(points, dtype=np.float64))
    app = np.atleast_2d(np.asarray(approaches, dtype=np.float64))
    if points.shape != app.shape or points.shape[1] != 3:
        raise RobotError(f"touch: points {points.shape} and approaches {app.shape} must both be (N, 3)")
    nrm = np.linalg.norm(app, axis=1, keepdims=True)
    if np.any(nrm < 1e-9):
        raise RobotError("touch: an approach direction has zero length")
    if not (math.isfinite(cone) and 0.0 <= cone < math.pi):
        raise RobotError(f"touch: approach_cone_rad must be in [0, pi) (got {cone!r})")
    app = app / nrm
    N = len(points)
    free = free_joints if free_joints is not None else robot.config.touch_free_joints
    chain = _PalmChain(robot, free)
    q_start = robot.q_vector(start)
    lower, upper = robot.lower[chain.idx], robot.upper[chain.idx]
    seeds = []
    for sd in _SEEDS:
        q = q_start.copy()
        for name, v in sd.items():
            if name in robot.dof_names and name in chain.free:
                q[robot.dof_names.index(name)] = v
        seeds.append(q)
    S = len(seeds)
    Q0 = np.repeat(np.stack(seeds)[None], N, 0).reshape(N * S, -1)
    p_t = np.repeat(points - standoff_m * app, S, 0)
    a_t = np.repeat(app, S, 0)
    Q, perr, aerr = _solve_palm(chain, Q0, p_t, a_t, lower, upper)
    Q, perr, aerr = Q.reshape(N, S, -1), perr.reshape(N, S), aerr.reshape(N, S)
    conv = (perr <= pos_tol) & (aerr <= ang_tol)
    # second round for targets without a solution: from the best attempt, turn each revolute
    # joint that ended on a limit half a turn the other way (e.g. the wrist roll), and re-solve
    retry = np.nonzero(~conv.any(1))[0]
    revolute = np.array([f not in BASE_DOFS and robot.urdf.joints[f].type != "prismatic" for f in chain.free])
    if len(retry) and revolute.any():
        b = np.argmin(perr[retry] + ORIENT_WEIGHT * aerr[retry], axis=1)
        Qb = Q[retry, b][:, chain.idx]
        at_lim = ((Qb <= lower + 1e-6) | (Qb >= upper - 1e-6)) & revolute
        if at_lim.any():
            flip = np.where(Qb <= lower + 1e-6, np.pi, -np.pi)
            Qr = Q[retry, b].copy()
            Qr[:, chain.idx] = np.clip(np.where(at_lim, Qb + flip, Qb), lower, upper)
            sel = at_lim.any(1)
            rows = retry[sel]
            Q2, pe2, ae2 = _solve_palm(chain, Qr[sel], points[rows] - standoff_m * app[rows], app[rows], lower, upper)
            # replace the worst seed of each retried target with the new attempt
            w = np.argmax(perr[rows] + ORIENT_WEIGHT * aerr[rows], axis=1)
            Q[rows, w], perr[rows, w], aerr[rows, w] = Q2, pe2, ae2
            conv = (perr <= pos_tol) & (aerr <= ang_tol)
    if cone > 0.0:
        # with a cone the position error is that of the palm's own ray (|palm + standoff * axis -
        # point|); an exact solution also has to meet it (it does, to the solver's precision)
        p_e, z_e, _, _ = chain.evaluate(Q.reshape(N * S, -1))
        perr = np.linalg.norm(p_e + standoff_m * z_e - np.repeat(points, S, 0), axis=1).reshape(N, S)
        conv &= (perr <= pos_tol) & (aerr <= cone)
    # rank converged candidates of each target by joint distance from the start
    dist = np.linalg.norm(Q[:, :, chain.idx] - q_start[chain.idx], axis=2)
    dist[~conv] = np.inf
    order = np.argsort(dist, axis=1, kind="stable")
    success, chosen, first_col = _select(robot, Q, conv, order, obstacles, margin, ignore, reasons)
    best = np.where(chosen >= 0, chosen, np.argmin(perr + ORIENT_WEIGHT * aerr, axis=1))
    rows = np.arange(N)
    Qbest, pbest, abest = Q[rows, best], perr[rows, best], aerr[rows, best]
    converged = conv.any(1)
    if cone > 0.0:
        # the cone phase for targets without an exact collision-free solution: the palm's ray
        # through the point, the axis as close to the approach as the arm allows, from the same
        # seeds plus the exact phase's best attempt
        rest = np.nonzero(~success)[0]
        if len(rest):
            n = len(rest)
            Qc0 = np.concatenate([np.repeat(np.stack(seeds)[None], n, 0), Qbest[rest][:, None]], 1)
            C = Qc0.shape[1]
            Qc, pc, ac = _solve_cone(chain, Qc0.reshape(n * C, -1), np.repeat(points[rest], C, 0),
                                     np.repeat(app[rest], C, 0), lower, upper, standoff_m)
            Qc, pc, ac = Qc.reshape(n, C, -1), pc.reshape(n, C), ac.reshape(n, C)
            convc = (pc <= pos_tol) & (ac <= cone)
            # nearest the requested approach first (in bins of ang_tol), then nearest the start
            distc = np.linalg.norm(Qc[:, :, chain.idx] - q_start[chain.idx], axis=2)
            binc = np.where(convc, np.floor(ac / max(ang_tol, 1e-9)), np.inf)
            orderc = np.lexsort((np.arange(C)[None].repeat(n, 0), distc, binc), axis=1)
            succ_c, chosen_c, col_c = _select(robot, Qc, convc, orderc, obstacles, margin, ignore, reasons)
            excess = pc + ORIENT_WEIGHT * np.maximum(ac - cone, 0.0)
            best_c = np.where(chosen_c >= 0, chosen_c, np.where(convc.any(1), orderc[:, 0], np.argmin(excess, 1)))
            r = np.arange(n)
            upd = succ_c | convc.any(1) | ~converged[rest]  # keep an exact attempt only if it was the better failure
            t = rest[upd]
            Qbest[t], pbest[t], abest[t] = Qc[r, best_c][upd], pc[r, best_c][upd], ac[r, best_c][upd]
            success[rest] = succ_c
            converged[rest] |= convc.any(1)
            for i, k in enumerate(rest):
                if first_col[k] is None:
                    first_col[k] = col_c[i]
    return dict(success=success, Q=Qbest, perr=pbest, aerr=abest, converged=converged, first_col=first_col,
                chain=chain, p_t=points - standoff_m * app, app=app, points=points)


def touch_ik(
    robot: Robot,
    point: Sequence[float],
    approach: Sequence[float],
    standoff_m: float = 0.10,
    obstacles: Obstacles | None = None,
    start: RobotState | None = None,
    free_joints: Sequence[str] | None = None,
    margin: float = 0.01,
    ignore: Mapping[str, Iterable[str]] | None = None,
    pos_tol_m: float = POS_TOL_M,
    ang_tol_rad: float = ANG_TOL_RAD,
    approach_cone_rad: float = APPROACH_CONE_RAD,
) -> IKResult:
    """Place the palm so that it touches ``point`` (3,) moving along its approach axis a: the palm
    centre at ``point - standoff_m * a`` (its ray through the point), a within
    ``approach_cone_rad`` of ``approach`` (3,) (into the surface, minus its normal).

    ``approach_cone_rad`` 0: a exactly along ``approach`` (within ``ang_tol_rad``; the position
    error is then that of the palm centre from ``point - standoff_m * approach``). Otherwise the
    exact pose is tried first; without a collision-free one the palm's ray through the point with
    a as close to ``approach`` as the joints allow (the angle a secondary objective of the solve).
    ``IKResult.angle_error_rad`` is the angle between a and ``approach``, ``IKResult.approach`` is
    a (move the palm along it); success needs the position within ``pos_tol_m`` and the angle
    within the cone.

    Only ``free_joints`` move (default robot.yaml ik.touch.free_joints: arm_lift, arm_flex,
    arm_roll, wrist_flex, wrist_roll; add "base_x", "base_y", "base_yaw" for a free base); every
    other value comes from ``start`` (default: the stow pose at the origin). Damped least squares
    from deterministic restarts within the joint limits; the solution nearest ``start`` that is
    free of collisions (all links vs ``obstacles`` grown by ``margin``, and self-collision) wins
    (in the cone: the one nearest ``approach``, then nearest ``start``).
    """
    start = robot.normalize(start) if start is not None else robot.stow_state()
    cone = float(approach_cone_rad)
    res = _touch_batch(robot, start, [point], [approach], obstacles, standoff_m, free_joints, margin, ignore,
                       pos_tol_m, ang_tol_rad, reasons=True, cone=cone)
    st = robot.state_from_q(res["Q"][0])
    perr, aerr = float(res["perr"][0]), float(res["aerr"][0])
    a = robot.palm_approach(st)
    if res["success"][0]:
        return IKResult(True, st, "", perr, aerr, a)
    if res["converged"][0]:
        c = res["first_col"][0]
        why = (f"self-collision: {c.link} with {c.other[5:]}" if c.other.startswith("self:")
               else f"collision: {c.link} with {c.other}") + f" (depth {c.depth:.3f} m, margin {margin} m)"
        return IKResult(False, st, why, perr, aerr, a)
    # no solution within the limits: is it the limits or the reach?
    chain = res["chain"]
    free_lo, free_hi = np.full(len(chain.idx), -np.inf), np.full(len(chain.idx), np.inf)
    if cone > 0.0:
        Qu, pu, au = _solve_cone(chain, res["Q"][:1], res["points"], res["app"], free_lo, free_hi, standoff_m)
        ang_lim = cone
    else:
        Qu, pu, au = _solve_palm(chain, res["Q"][:1], res["p_t"], res["app"], free_lo, free_hi)
        ang_lim = ang_tol_rad
    target_d = float(np.linalg.norm(res["p_t"][0] - robot.world_from_link(start, robot.config.palm_link)[:3, 3]))
    if pu[0] <= pos_tol_m and au[0] <= ang_lim:
        viol = robot.limit_violations(robot.state_from_q(Qu[0]))
        if viol:
            return IKResult(False, st, "joint limits: the pose needs " + "; ".join(viol), perr, aerr, a)
    what = (f"with its approach ray within {pos_tol_m * 1000:.0f} mm of the point and {math.degrees(cone):.1f} deg "
            f"of the approach" if cone > 0.0 else
            f"within {pos_tol_m * 1000:.0f} mm / {math.degrees(ang_tol_rad):.1f} deg")
    return IKResult(
        False, st,
        f"out of reach: no palm pose {what} "
        f"(best {perr * 1000:.0f} mm, {math.degrees(aerr):.1f} deg; palm target {target_d:.2f} m from the start palm; "
        f"free joints {', '.join(chain.free)})",
        perr, aerr, a,
    )


def touch_reachability(
    robot: Robot,
    start: RobotState,
    points: np.ndarray,
    approaches: np.ndarray,
    obstacles: Obstacles | None = None,
    standoff_m: float = 0.10,
    free_joints: Sequence[str] | None = None,
    margin: float = 0.01,
    ignore: Mapping[str, Iterable[str]] | None = None,
    pos_tol_m: float = POS_TOL_M,
    ang_tol_rad: float = ANG_TOL_RAD,
    approach_cone_rad: float = APPROACH_CONE_RAD,
) -> tuple[np.ndarray, list[RobotState | None]]:
    """:func:`touch_ik` vectorised over N targets: points (N, 3), approaches (N, 3).

    Returns success (N,) bool and states (N,) (the solution, or None where it failed; the achieved
    approach is ``robot.palm_approach(state)``). The same solver, restarts, approach cone and
    collision checks as :func:`touch_ik`, so the two agree.
    """
    start = robot.normalize(start)
    res = _touch_batch(robot, start, points, approaches, obstacles, standoff_m, free_joints, margin, ignore,
                       pos_tol_m, ang_tol_rad, reasons=False, cone=float(approach_cone_rad))
    states = [robot.state_from_q(q) if ok else None for q, ok in zip(res["Q"], res["success"])]
    return res["success"], states
