"""SE(3) and quaternion helpers.

Conventions (docs/conventions.md):

* ``T_a_b`` is a 4x4 homogeneous matrix mapping points from frame ``b`` to frame ``a``:
  ``points_a = T_a_b @ points_b``.
* Quaternions are ``(w, x, y, z)``, Hamilton convention, active rotation; arrays of them are
  ``(..., 4)``. Functions that return quaternions return them with ``w >= 0``.
* A "pose7" is the row ``x, y, z, qw, qx, qy, qz`` used in the pose CSV and COCO ``pose`` fields.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from vispose.errors import VisposeError
from vispose.typing import F64

#: Quaternions read from files may differ from unit length by this much (rounding of written
#: digits); farther off they are refused (:func:`unit_quat`).
UNIT_QUAT_TOL = 1e-3

#: Translations read from files must be within this many metres of the origin (10,000 km:
#: beyond any scene; 1e300 would overflow the render's box arithmetic into NaN).
MAX_TRANSLATION_M = 1e7


def _quat_norm(q: F64) -> F64:
    """Norms of ``(..., 4)`` without overflow for huge finite components."""
    scale = np.max(np.abs(q), axis=-1, keepdims=True)
    safe = np.where(scale > 0, scale, 1.0)
    norm: F64 = np.linalg.norm(q / safe, axis=-1, keepdims=True) * safe
    return norm


def _checked_norm(q_wxyz: ArrayLike, tol: float) -> tuple[F64, F64]:
    """``(q, |q|)`` of quaternion(s) ``(..., 4)``; raise on a bad shape, non-finite values or a
    norm below ``tol``."""
    q = np.asarray(q_wxyz, dtype=np.float64)
    if q.shape[-1] != 4:
        raise VisposeError(f"a quaternion needs 4 values (w, x, y, z), got {q.shape[-1]}")
    if not np.all(np.isfinite(q)):
        raise VisposeError("quaternion has NaN or infinite values")
    n = _quat_norm(q)
    if np.any(n < tol):
        raise VisposeError("quaternion has zero norm", hint="write a unit quaternion w, x, y, z")
    return q, n


def normalize_quat(q_wxyz: ArrayLike, *, tol: float = 1e-6) -> F64:
    """Normalize quaternion(s) ``(..., 4)``; raise on zero norm or non-finite values."""
    q, n = _checked_norm(q_wxyz, tol)
    out: F64 = q / n
    return out


def unit_quat(q_wxyz: ArrayLike) -> F64:
    """A quaternion ``(..., 4)`` (w, x, y, z) read from a file: refused when non-finite, zero or
    not of unit length (off by more than :data:`UNIT_QUAT_TOL`: a file holding ``2, 0, 0, 0``
    is wrong, not a rotation), and normalized exactly (written digits are rounded)."""
    q, n = _checked_norm(q_wxyz, 1e-6)
    off = np.abs(n - 1.0).ravel()
    if float(off.max()) > UNIT_QUAT_TOL:
        raise VisposeError(
            f"quaternion is not of unit length (norm {float(n.ravel()[int(np.argmax(off))]):.6g})",
            hint="write a unit quaternion w, x, y, z (divide it by its norm)",
        )
    out: F64 = q / n
    return out


def quat_to_matrix(q_wxyz: ArrayLike) -> F64:
    """Rotation matrices ``(..., 3, 3)`` from quaternions ``(..., 4)`` (w, x, y, z).

    The quaternion is normalized first.
    """
    q = normalize_quat(q_wxyz)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - w * z)
    out[..., 0, 2] = 2 * (x * z + w * y)
    out[..., 1, 0] = 2 * (x * y + w * z)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - w * x)
    out[..., 2, 0] = 2 * (x * z - w * y)
    out[..., 2, 1] = 2 * (y * z + w * x)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quat(R: ArrayLike) -> F64:
    """Quaternions ``(..., 4)`` (w, x, y, z), ``w >= 0``, from rotation matrices ``(..., 3, 3)``.

    Uses Shepperd's method (numerically stable for every rotation).
    """
    m = np.asarray(R, dtype=np.float64)
    batch = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    diag = np.stack([m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=1)
    choice = np.argmax(np.concatenate([tr[:, None], diag], axis=1), axis=1)
    q = np.empty((m.shape[0], 4))
    for c in range(4):
        sel = choice == c
        if not np.any(sel):
            continue
        a = m[sel]
        if c == 0:
            s = np.sqrt(1.0 + tr[sel]) * 2
            q[sel] = np.stack(
                [
                    0.25 * s,
                    (a[:, 2, 1] - a[:, 1, 2]) / s,
                    (a[:, 0, 2] - a[:, 2, 0]) / s,
                    (a[:, 1, 0] - a[:, 0, 1]) / s,
                ],
                axis=1,
            )
        elif c == 1:
            s = np.sqrt(1.0 + a[:, 0, 0] - a[:, 1, 1] - a[:, 2, 2]) * 2
            q[sel] = np.stack(
                [
                    (a[:, 2, 1] - a[:, 1, 2]) / s,
                    0.25 * s,
                    (a[:, 0, 1] + a[:, 1, 0]) / s,
                    (a[:, 0, 2] + a[:, 2, 0]) / s,
                ],
                axis=1,
            )
        elif c == 2:
            s = np.sqrt(1.0 + a[:, 1, 1] - a[:, 0, 0] - a[:, 2, 2]) * 2
            q[sel] = np.stack(
                [
                    (a[:, 0, 2] - a[:, 2, 0]) / s,
                    (a[:, 0, 1] + a[:, 1, 0]) / s,
                    0.25 * s,
                    (a[:, 1, 2] + a[:, 2, 1]) / s,
                ],
                axis=1,
            )
        else:
            s = np.sqrt(1.0 + a[:, 2, 2] - a[:, 0, 0] - a[:, 1, 1]) * 2
            q[sel] = np.stack(
                [
                    (a[:, 1, 0] - a[:, 0, 1]) / s,
                    (a[:, 0, 2] + a[:, 2, 0]) / s,
                    (a[:, 1, 2] + a[:, 2, 1]) / s,
                    0.25 * s,
                ],
                axis=1,
            )
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 0] < 0] *= -1
    return q.reshape(batch + (4,))


def rotvec_to_matrix(rotvec: ArrayLike) -> F64:
    """Rotation matrices ``(..., 3, 3)`` from rotation vectors ``(..., 3)`` (axis * angle, radians)."""
    v = np.asarray(rotvec, dtype=np.float64)
    angle = np.linalg.norm(v, axis=-1, keepdims=True)
    half = 0.5 * angle
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(angle > 1e-12, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
    q = np.concatenate([np.cos(half), v * k], axis=-1)
    return quat_to_matrix(q)


def matrix_to_rotvec(R: ArrayLike) -> F64:
    """Rotation vectors ``(..., 3)`` from rotation matrices ``(..., 3, 3)``."""
    q = matrix_to_quat(R)
    w = np.clip(q[..., :1], -1.0, 1.0)
    xyz = q[..., 1:]
    s = np.linalg.norm(xyz, axis=-1, keepdims=True)
    angle = 2.0 * np.arctan2(s, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(s > 1e-12, angle / np.where(s > 0, s, 1.0), 2.0)
    return xyz * k


def make_T(R: ArrayLike, t: ArrayLike) -> F64:
    """Homogeneous ``(..., 4, 4)`` from rotation ``(..., 3, 3)`` and translation ``(..., 3)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_T(T_a_b: ArrayLike) -> F64:
    """``T_b_a`` from ``T_a_b`` (rigid inverse, ``(..., 4, 4)``)."""
    T = np.asarray(T_a_b, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def transform_points(T_a_b: ArrayLike, points_b: ArrayLike) -> F64:
    """Map points ``(N, 3)`` from frame b to frame a."""
    T = np.asarray(T_a_b, dtype=np.float64)
    p = np.asarray(points_b, dtype=np.float64)
    return p @ T[:3, :3].T + T[:3, 3]


def pose7_to_T(pose7: ArrayLike) -> F64:
    """``(..., 4, 4)`` from ``(..., 7)`` rows ``x, y, z, qw, qx, qy, qz`` (as read from files: the
    quaternion must be of unit length, :func:`unit_quat`)."""
    p = np.asarray(pose7, dtype=np.float64)
    if p.shape[-1] != 7:
        raise VisposeError(f"a pose needs 7 values x,y,z,qw,qx,qy,qz, got {p.shape[-1]}")
    if not np.all(np.isfinite(p)):
        raise VisposeError("pose has NaN or infinite values")
    if np.any(np.abs(p[..., :3]) > MAX_TRANSLATION_M):
        raise VisposeError(
            f"pose translation beyond {MAX_TRANSLATION_M:g} m", hint="translations are in metres: check the units"
        )
    return make_T(quat_to_matrix(unit_quat(p[..., 3:])), p[..., :3])


def T_to_pose7(T: ArrayLike) -> F64:
    """``(..., 7)`` rows ``x, y, z, qw, qx, qy, qz`` (``qw >= 0``) from ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=np.float64)
    return np.concatenate([T[..., :3, 3], matrix_to_quat(T[..., :3, :3])], axis=-1)


def rotation_angle(R_a: ArrayLike, R_b: ArrayLike) -> F64:
    """Angle in radians of ``R_a^T R_b`` (the geodesic distance between two rotations)."""
    Ra = np.asarray(R_a, dtype=np.float64)
    Rb = np.asarray(R_b, dtype=np.float64)
    rel = np.swapaxes(Ra, -1, -2) @ Rb
    q = matrix_to_quat(rel)
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def quat_multiply(q1_wxyz: ArrayLike, q2_wxyz: ArrayLike) -> F64:
    """Hamilton product ``q1 * q2`` of ``(..., 4)`` quaternions (w, x, y, z)."""
    a = np.asarray(q1_wxyz, dtype=np.float64)
    b = np.asarray(q2_wxyz, dtype=np.float64)
    w1, x1, y1, z1 = np.moveaxis(a, -1, 0)
    w2, x2, y2, z2 = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=-1,
    )


def slerp(q0_wxyz: ArrayLike, q1_wxyz: ArrayLike, s: ArrayLike) -> F64:
    """Spherical linear interpolation from ``q0`` (s = 0) to ``q1`` (s = 1), shortest path."""
    q0 = normalize_quat(q0_wxyz)
    q1 = normalize_quat(q1_wxyz)
    s = np.asarray(s, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    omega = np.arccos(np.clip(dot, -1.0, 1.0))
    so = np.sin(omega)
    with np.errstate(invalid="ignore", divide="ignore"):
        a = np.where(so > 1e-9, np.sin((1 - s) * omega) / np.where(so > 0, so, 1), 1 - s)
        b = np.where(so > 1e-9, np.sin(s * omega) / np.where(so > 0, so, 1), s)
    q = a * q0 + b * q1
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def interpolate_T(T0: ArrayLike, T1: ArrayLike, s: float) -> F64:
    """Pose between ``T0`` (s = 0) and ``T1`` (s = 1): slerp rotation, linear translation."""
    T0 = np.asarray(T0, dtype=np.float64)
    T1 = np.asarray(T1, dtype=np.float64)
    q = slerp(matrix_to_quat(T0[:3, :3]), matrix_to_quat(T1[:3, :3]), s)
    t = (1 - s) * T0[:3, 3] + s * T1[:3, 3]
    return make_T(quat_to_matrix(q), t)


def euler_xyz_to_matrix(roll: float, pitch: float, yaw: float) -> F64:
    """``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (radians); the roll/pitch/yaw of the annotator fields."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def matrix_to_euler_xyz(R: ArrayLike) -> tuple[float, float, float]:
    """Inverse of :func:`euler_xyz_to_matrix`: ``(roll, pitch, yaw)`` in radians."""
    m = np.asarray(R, dtype=np.float64)
    pitch = float(np.arcsin(np.clip(-m[2, 0], -1.0, 1.0)))
    if abs(m[2, 0]) < 1 - 1e-9:
        roll = float(np.arctan2(m[2, 1], m[2, 2]))
        yaw = float(np.arctan2(m[1, 0], m[0, 0]))
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = float(np.arctan2(-m[0, 1], m[1, 1]))
    return roll, pitch, yaw


def orthonormalize(R: ArrayLike) -> F64:
    """The rotation nearest to ``R`` (3, 3) in the Frobenius norm (polar factor by SVD, det +1):
    a rotation drifted by rounding (chained edits), a sum of rotations (their chordal mean), a
    matrix with scale in it.

    Rounding in chained edits drifts a rotation away from orthonormal a little at every step;
    projecting back wherever a pose is stored keeps it exact to ~1e-15 however many edits
    follow."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    if np.linalg.det(U @ Vt) < 0:
        U[:, -1] = -U[:, -1]
    return np.asarray(U @ Vt, dtype=np.float64)


def rigid_fit(points_src: F64, points_dst: F64) -> F64:
    """``T_dst_src`` minimising the squared distances ``|T p_src - p_dst|`` (Kabsch, (N, 3) each, N >= 3)."""
    src = np.asarray(points_src, dtype=np.float64)
    dst = np.asarray(points_dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise ValueError("rigid_fit needs two (N, 3) arrays with N >= 3")
    cs, cd = src.mean(axis=0), dst.mean(axis=0)
    H = (src - cs).T @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0)])
    R = Vt.T @ D @ U.T
    return make_T(R, cd - R @ cs)


__all__ = [
    "T_to_pose7",
    "euler_xyz_to_matrix",
    "interpolate_T",
    "invert_T",
    "make_T",
    "matrix_to_euler_xyz",
    "matrix_to_quat",
    "matrix_to_rotvec",
    "normalize_quat",
    "orthonormalize",
    "unit_quat",
    "pose7_to_T",
    "quat_multiply",
    "quat_to_matrix",
    "rotation_angle",
    "rotvec_to_matrix",
    "slerp",
]
