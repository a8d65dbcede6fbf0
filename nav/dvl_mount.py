"""DVL mounting: misalignment and lever-arm correction to the reference point (the IMU).

A bottom-track DVL measures its own velocity over ground in its frame d. The
navigation methods want the velocity of the reference point (the IMU) in b:

    v_dvl_b = C_bd v_d                        misalignment, d to b
    v_imu_b = v_dvl_b - omega_nb_b x r_imu_to_dvl_b     lever arm (Groves Eq. 14.xx / paper Eq. 38)

``C_bd`` and the lever arm come from the mounting metadata
(:func:`nav.mounting.device_mounting`): ``misalignment_deg = [roll, pitch,
yaw]`` of d relative to b, a ZYX rotation ``C_bd = Rz(yaw) Ry(pitch) Rx(roll)``
(:func:`nav.rotations.euler_zyx_to_dcm`). With a DVL mounted 2.6 deg to
starboard in yaw, a ping straight along its x axis is a velocity 2.6 deg to
starboard of the bow in b.

The angular rate is the gyro's (earth rate, about 7e-5 rad/s, is neglected:
at an 18 m lever arm it is 1 mm/s).
"""

from __future__ import annotations

import numpy as np

def dvl_velocity_at_reference(v_d: np.ndarray, omega_b: np.ndarray, C_bd: np.ndarray, r_imu_to_dvl_b: np.ndarray) -> np.ndarray:
    """Velocity of the reference point in b, (N, 3), from DVL pings v_d (N, 3) and the body rate omega_b (N, 3)."""
    v_d = np.asarray(v_d, dtype=float).reshape(-1, 3)
    omega_b = np.asarray(omega_b, dtype=float).reshape(-1, 3)
    return v_d @ C_bd.T - np.cross(omega_b, r_imu_to_dvl_b)


def rate_at(imu_t_ns: np.ndarray, omega_b: np.ndarray, t_ns: np.ndarray, window_ns: int = 100_000_000) -> np.ndarray:
    """Body rate (N, 3) at times t_ns: mean of the IMU samples within +/- window_ns/2 (nearest sample if none).

    Only the samples around each query are touched (no pass over the whole IMU stream).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    n = len(imu_t_ns)
    lo = np.searchsorted(imu_t_ns, t_ns - window_ns // 2, "left")
    hi = np.searchsorted(imu_t_ns, t_ns + window_ns // 2, "right")
    width = int(np.max(hi - lo)) if len(t_ns) else 0
    near = np.clip(np.searchsorted(imu_t_ns, t_ns), 0, max(n - 1, 0))
    if width == 0:
        return omega_b[near]
    if len(t_ns) <= RATE_PIECE_ROWS:
        return _window_mean(omega_b, lo, hi, near, width, n)
    # the queries a piece at a time, each with the whole's window width (the same sums, bit for bit): the
    # (queries, width, 3) temporaries of a day's pings are a piece's
    out = np.empty((len(t_ns),) + np.shape(omega_b)[1:], np.result_type(np.asarray(omega_b[:1]).dtype, np.float64))
    for a in range(0, len(t_ns), RATE_PIECE_ROWS):
        b = a + RATE_PIECE_ROWS
        out[a:b] = _window_mean(omega_b, lo[a:b], hi[a:b], near[a:b], width, n)
    return out


#: the queries :func:`rate_at` takes at a time (its temporaries: rows x window width x 3 doubles)
RATE_PIECE_ROWS = 1 << 15


def _window_mean(omega_b, lo, hi, near, width: int, n: int) -> np.ndarray:
    """:func:`rate_at`'s mean of the samples ``lo`` to ``hi`` (exclusive) of each query, over ``width`` rows."""
    idx = lo[:, None] + np.arange(width)[None, :]
    inside = idx < hi[:, None]
    vals = omega_b[np.minimum(idx, n - 1)] * inside[:, :, None]
    cnt = inside.sum(axis=1)
    return np.where((cnt > 0)[:, None], vals.sum(axis=1) / np.maximum(cnt, 1)[:, None], omega_b[near])
