"""Rotations: one home for ZYX Euler angles, direction cosine matrices and quaternions.

Conventions (as in :mod:`nav`): a DCM ``C_ab`` maps a vector from frame b
into frame a (``v_a = C_ab v_b``). Euler angles are ZYX (yaw, then pitch,
then roll) of the rotated frame relative to the reference frame::

    C_ab = Rz(yaw) Ry(pitch) Rx(roll)                       (Groves Eq. 2.22)

so that ``C_nb`` of a vessel is built from its roll, pitch and heading, and
``C_bd`` of a mounted device from the mounting's misalignment (roll, pitch,
yaw of the device frame d relative to b). Quaternions are Hamilton,
scalar first; the order lives in the name (``q_nb_wxyz``). Rerun's scalar-last
order is made at viz's boundary (``viz.layout.q_wxyz_to_xyzw``).

Two spellings of the same matrix: :func:`euler_zyx_to_dcm` on numpy arrays
(any broadcast shape) and :func:`euler_zyx_to_dcm_nb`, compiled, for scalars
inside numba loops; both evaluate the same closed form in the same order, so
they give the same bits.
"""

from __future__ import annotations

import numpy as np
from numba import njit


def euler_zyx_to_dcm(roll, pitch, yaw) -> np.ndarray:
    """DCM ``Rz(yaw) Ry(pitch) Rx(roll)``: maps the rotated frame into the reference frame.

    Parameters
    ----------
    roll, pitch, yaw : float or arrays broadcastable to a shape S, rad

    Returns
    -------
    (3, 3) for scalars, (*S, 3, 3) for arrays
    """
    roll, pitch, yaw = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    return np.stack([
        np.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], axis=-1),
        np.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], axis=-1),
        np.stack([-sp, cp * sr, cp * cr], axis=-1),
    ], axis=-2)


@njit(cache=True)
def euler_zyx_to_dcm_nb(roll, pitch, yaw):
    """:func:`euler_zyx_to_dcm` of scalars (rad), compiled, and its derivative with respect to yaw.

    Returns
    -------
    C : (3, 3) ``Rz(yaw) Ry(pitch) Rx(roll)``
    dC_dyaw : (3, 3) ``dRz/dyaw Ry(pitch) Rx(roll)``
    """
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    C = np.empty((3, 3))
    C[0, 0] = cy * cp
    C[0, 1] = cy * sp * sr - sy * cr
    C[0, 2] = cy * sp * cr + sy * sr
    C[1, 0] = sy * cp
    C[1, 1] = sy * sp * sr + cy * cr
    C[1, 2] = sy * sp * cr - cy * sr
    C[2, 0] = -sp
    C[2, 1] = cp * sr
    C[2, 2] = cp * cr
    dC = np.zeros((3, 3))
    dC[0, 0] = -C[1, 0]
    dC[0, 1] = -C[1, 1]
    dC[0, 2] = -C[1, 2]
    dC[1, 0] = C[0, 0]
    dC[1, 1] = C[0, 1]
    dC[1, 2] = C[0, 2]
    return C, dC


def dcm_to_euler_zyx(C) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(roll, pitch, yaw) in rad of a DCM (..., 3, 3) built as :func:`euler_zyx_to_dcm` (Groves Eq. 2.17)."""
    C = np.asarray(C, dtype=float)
    roll = np.arctan2(C[..., 2, 1], C[..., 2, 2])
    pitch = np.arcsin(np.clip(-C[..., 2, 0], -1.0, 1.0))
    yaw = np.arctan2(C[..., 1, 0], C[..., 0, 0])
    return roll, pitch, yaw


def euler_zyx_to_quat_wxyz(roll, pitch, yaw) -> np.ndarray:
    """Quaternion (scalar first, scalar >= 0) of ZYX Euler angles in rad; arrays of shape S give (*S, 4)."""
    roll, pitch, yaw = np.broadcast_arrays(*(0.5 * np.asarray(a, dtype=float) for a in (roll, pitch, yaw)))
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    q = np.stack([
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    ], axis=-1)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def quat_wxyz_to_dcm(q_wxyz) -> np.ndarray:
    """DCM (..., 3, 3) of unit quaternions (..., 4), scalar first."""
    q = np.asarray(q_wxyz, dtype=float)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack([
        np.stack([1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y)], axis=-1),
        np.stack([2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x)], axis=-1),
        np.stack([2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)], axis=-1),
    ], axis=-2)


__all__ = ["dcm_to_euler_zyx", "euler_zyx_to_dcm", "euler_zyx_to_dcm_nb", "euler_zyx_to_quat_wxyz", "quat_wxyz_to_dcm"]
