"""Losses of SilhoNet-Fisheye, with orientations reduced by each category's symmetries.

The orientation loss is SilhoNet's ``log(eps + 1 - |<q, q_gt>|)`` taken at the symmetric
equivalent of the ground truth closest to the prediction. Symmetries act in the model frame,
``R_gt S`` i.e. ``q_gt * s`` (so they act the same on the apparent orientation ``R_p = R_adj R``):

* discrete rotations ``D_k``: the maximum of ``|<q, q_gt d_k>|`` over ``k``;
* a continuous axis ``a``: ``q_gt d_k (cos(alpha/2), sin(alpha/2) a) = cos(alpha/2) q_k + sin(alpha/2) q_k (0, a)``
  is linear in ``(cos, sin)``, so the maximum over ``alpha`` of ``|<q, .>|`` is
  ``sqrt(<q, q_k>^2 + <q, q_k (0, a)>^2)`` (closed form, no sampling);
* two independent continuous axes leave no orientation to learn: the loss is ``log(eps)`` (zero gradient).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

from vispose.models import Symmetry
from vispose.transforms import matrix_to_quat


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    """Hamilton product of ``(..., 4)`` quaternions ``(w, x, y, z)`` (as :func:`vispose.transforms.quat_multiply`)."""
    w1, x1, y1, z1 = a.unbind(-1)
    w2, x2, y2, z2 = b.unbind(-1)
    return torch.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        dim=-1,
    )


@dataclass(frozen=True)
class SymmetryTables:
    """Per-category symmetry tensors: ``discrete (K, D, 4)`` quaternions padded with ``mask (K, D)``,
    ``axis (K, 3)`` with ``has_axis (K,)``, and ``free (K,)`` (two or more independent axes)."""

    discrete: Tensor
    mask: Tensor
    axis: Tensor
    has_axis: Tensor
    free: Tensor

    def to(self, device: torch.device | str) -> SymmetryTables:
        return SymmetryTables(*(t.to(device) for t in (self.discrete, self.mask, self.axis, self.has_axis, self.free)))


def _independent_axes(axes: Sequence[np.ndarray]) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    for a in axes:
        v = np.asarray(a, dtype=np.float64)
        v = v / np.linalg.norm(v)
        if all(np.linalg.norm(np.cross(v, o)) > 1e-6 for o in out):
            out.append(v)
    return out


def symmetry_tables(symmetries: Sequence[Symmetry]) -> SymmetryTables:
    """Tensors of :class:`SymmetryTables` for the categories in class-index order."""
    K = len(symmetries)
    D = max((len(s.discrete) for s in symmetries), default=1) or 1
    disc = np.zeros((K, D, 4))
    disc[:, :, 0] = 1.0
    mask = np.zeros((K, D), dtype=bool)
    axis = np.zeros((K, 3))
    has_axis = np.zeros(K, dtype=bool)
    free = np.zeros(K, dtype=bool)
    for k, s in enumerate(symmetries):
        rots = list(s.discrete) or [np.eye(3)]
        for j, R in enumerate(rots):
            disc[k, j] = matrix_to_quat(np.asarray(R, dtype=np.float64))
            mask[k, j] = True
        axes = _independent_axes(s.continuous)
        if len(axes) >= 2:
            free[k] = True
        elif axes:
            axis[k] = axes[0]
            has_axis[k] = True
    return SymmetryTables(
        torch.tensor(disc, dtype=torch.float32),
        torch.tensor(mask),
        torch.tensor(axis, dtype=torch.float32),
        torch.tensor(has_axis),
        torch.tensor(free),
    )


def symmetric_alignment(q: Tensor, q_gt: Tensor, class_index: Tensor, tables: SymmetryTables) -> Tensor:
    """``max |<q, q_gt s>|`` over the symmetries ``s`` of each ROI's category, ``(R,)`` in [0, 1]."""
    q = F.normalize(q, dim=-1)
    q_gt = F.normalize(q_gt.to(q.dtype), dim=-1)
    disc = tables.discrete.to(q.dtype)[class_index]  # (R, D, 4)
    qk = quat_mul(q_gt[:, None, :].expand_as(disc), disc)
    dot0 = (q[:, None, :] * qk).sum(-1)
    axis = tables.axis.to(q.dtype)[class_index]  # (R, 3)
    pure = torch.cat([torch.zeros_like(axis[:, :1]), axis], dim=1)[:, None, :].expand_as(qk)
    dot1 = (q[:, None, :] * quat_mul(qk, pure)).sum(-1)
    has_axis = tables.has_axis[class_index][:, None]
    best = torch.where(has_axis, torch.sqrt(dot0 * dot0 + dot1 * dot1 + 1e-12), dot0.abs())
    best = torch.where(tables.mask[class_index], best, torch.zeros_like(best)).amax(dim=1)
    best = torch.where(tables.free[class_index], torch.ones_like(best), best)
    return best.clamp(0.0, 1.0)


def rotation_loss(q: Tensor, q_gt: Tensor, class_index: Tensor, tables: SymmetryTables, eps: float) -> Tensor:
    """SilhoNet's orientation loss ``log(eps + 1 - |<q, q_gt>|)``, symmetry-reduced, per ROI ``(R,)``."""
    return torch.log(eps + 1.0 - symmetric_alignment(q, q_gt, class_index, tables))


def symmetric_angle(q: Tensor, q_gt: Tensor, class_index: Tensor, tables: SymmetryTables) -> Tensor:
    """The symmetry-reduced angle (radians) between the rotations of ``q`` and ``q_gt``, ``(R,)``."""
    return 2.0 * torch.acos(symmetric_alignment(q, q_gt, class_index, tables).clamp(max=1.0))


def translation_losses(out: dict[str, Tensor], offset_gt: Tensor, distance_gt: Tensor) -> tuple[Tensor, Tensor]:
    """Per-ROI L1 of the normalised offset (raw output against the clipped target) and the relative
    distance error ``|d - d_gt| / d_gt``."""
    off = F.smooth_l1_loss(out["offset_raw"], offset_gt.clamp(-1.0, 1.0), reduction="none", beta=0.05).sum(1)
    dist = (out["distance"] - distance_gt).abs() / distance_gt.clamp_min(1e-6)
    return off, dist


def silhouette_loss(logits: Tensor, target: Tensor) -> Tensor:
    """Per-ROI mean binary cross-entropy of the silhouette logits against soft targets in [0, 1]."""
    return F.binary_cross_entropy_with_logits(logits, target, reduction="none").flatten(1).mean(1)


__all__ = [
    "SymmetryTables",
    "quat_mul",
    "rotation_loss",
    "silhouette_loss",
    "symmetric_alignment",
    "symmetric_angle",
    "symmetry_tables",
    "translation_losses",
]
