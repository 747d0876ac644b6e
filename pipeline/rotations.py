"""Differentiable rotation helpers (torch), batched over any leading dimensions.

Euler convention used for every joint angle in hmr-studio: a triple ``(x, y, z)`` in radians
means the rotation ``R = Rz(z) @ Ry(y) @ Rx(x)``, i.e. first about X, then about the (fixed) Y,
then about the (fixed) Z axis of the joint's reference frame. See docs/conventions.md.
"""
from __future__ import annotations

import torch


def _rot_x(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([o, z, z, z, c, -s, z, s, c], -1).reshape(*a.shape, 3, 3)


def _rot_y(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, z, s, z, o, z, -s, z, c], -1).reshape(*a.shape, 3, 3)


def _rot_z(a: torch.Tensor) -> torch.Tensor:
    c, s = torch.cos(a), torch.sin(a)
    o, z = torch.ones_like(a), torch.zeros_like(a)
    return torch.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*a.shape, 3, 3)


def euler_xyz_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """Euler angles ``(..., 3)`` [rad] to rotation matrices ``(..., 3, 3)``: ``Rz @ Ry @ Rx``."""
    return _rot_z(angles[..., 2]) @ _rot_y(angles[..., 1]) @ _rot_x(angles[..., 0])


def axis_angle_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Rotation vectors ``(..., 3)`` [rad] to matrices ``(..., 3, 3)`` (Rodrigues, safe at zero)."""
    theta2 = (rotvec * rotvec).sum(-1, keepdim=True)
    theta = torch.sqrt(theta2.clamp_min(1e-24))
    small = theta2 < 1e-12
    # sin(t)/t and (1-cos t)/t^2 with their Taylor expansions near zero
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-24))
    x, y, z = rotvec.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], -1).reshape(*rotvec.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=rotvec.dtype, device=rotvec.device).expand_as(k)
    return eye + a[..., None] * k + b[..., None] * (k @ k)


def matrix_to_axis_angle(matrix: torch.Tensor) -> torch.Tensor:
    """Rotation matrices ``(..., 3, 3)`` to rotation vectors ``(..., 3)`` (not for angles near pi)."""
    cos = ((matrix[..., 0, 0] + matrix[..., 1, 1] + matrix[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    w = torch.stack(
        [
            matrix[..., 2, 1] - matrix[..., 1, 2],
            matrix[..., 0, 2] - matrix[..., 2, 0],
            matrix[..., 1, 0] - matrix[..., 0, 1],
        ],
        -1,
    )
    sin = torch.sin(theta)
    scale = torch.where(sin.abs() < 1e-8, 0.5 * torch.ones_like(theta), theta / (2 * sin))
    return w * scale[..., None]
