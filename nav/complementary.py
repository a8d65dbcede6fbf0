"""Roll and pitch by a complementary filter, as the paper did (section 3.2).

Gyro-propagated Euler angles are pulled toward the accelerometer's levelling
solution with a small gain ``k`` (the paper: 0.01 per IMU sample)::

    roll_g  = roll + (p + sin(roll) tan(pitch) q + cos(roll) tan(pitch) r) dt   (Groves Eq. 2.58)
    pitch_g = pitch + (cos(roll) q - sin(roll) r) dt
    roll    = (1 - k) roll_g + k atan2(-f_y, -f_z)
    pitch   = (1 - k) pitch_g + k atan2(f_x, sqrt(f_y^2 + f_z^2))

The accelerometer solution assumes the specific force is gravity alone. On a
turning ship the centripetal acceleration ``omega x v_b`` tilts it (about
0.6 deg per 0.1 m/s^2); pass the body velocity ``v_b`` to remove it.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, inline="always")
def _step(roll, pitch, p, q, r, fx, fy, fz, vx, vy, vz, dt, gain):
    """One sample of the filter: (roll, pitch) propagated by the rates over dt and pulled toward the levelling."""
    tp = np.tan(pitch)
    sr, cr = np.sin(roll), np.cos(roll)
    roll_g = roll + (p + sr * tp * q + cr * tp * r) * dt
    pitch_g = pitch + (cr * q - sr * r) * dt
    # specific force minus the centripetal part omega x v_b (a_b = f_b - g_b)
    fx = fx - (q * vz - r * vy)
    fy = fy - (r * vx - p * vz)
    fz = fz - (p * vy - q * vx)
    roll_a = np.arctan2(-fy, -fz)
    pitch_a = np.arctan2(fx, np.sqrt(fy * fy + fz * fz))
    d_roll = (roll_a - roll_g + np.pi) % (2.0 * np.pi) - np.pi
    return roll_g + gain * d_roll, pitch_g + gain * (pitch_a - pitch_g)


@njit(cache=True, nogil=True)
def _run(t_s, omega_ib_b, f_ib_b, v_b, gain, roll0, pitch0, out):
    n = t_s.shape[0]
    roll, pitch = roll0, pitch0
    out[0, 0], out[0, 1] = roll, pitch
    for i in range(1, n):
        roll, pitch = _step(roll, pitch, omega_ib_b[i, 0], omega_ib_b[i, 1], omega_ib_b[i, 2], f_ib_b[i, 0],
                            f_ib_b[i, 1], f_ib_b[i, 2], v_b[i, 0], v_b[i, 1], v_b[i, 2], t_s[i] - t_s[i - 1], gain)
        out[i, 0], out[i, 1] = roll, pitch


def complementary_roll_pitch(t_s, omega_ib_b, f_ib_b, gain=0.01, v_b=None, n_level=100, start=None):
    """Roll and pitch (rad) at every IMU sample.

    Causal: the value at a sample depends on the samples up to it only. To
    continue a run over the next samples (live), pass the last sample of the
    previous run as row 0 of the arrays and its output as ``start``: the
    rows after it come out as one run over all would give them.

    Parameters
    ----------
    t_s : (N,) sample times, s
    omega_ib_b : (N, 3) angular rate, rad/s
    f_ib_b : (N, 3) specific force, m/s^2
    gain : accelerometer gain per sample (paper: 0.01)
    v_b : (N, 3) body-frame velocity for the centripetal correction, m/s, or None
    n_level : samples averaged for the initial levelling
    start : (roll, pitch) at row 0, rad, instead of the levelling (None: level)

    Returns
    -------
    (N, 2) roll, pitch
    """
    if not 0.0 < gain <= 1.0:
        raise ValueError(f"complementary gain must be in (0, 1], got {gain}")
    t_s = np.ascontiguousarray(t_s, float)
    n = t_s.shape[0]
    w = np.ascontiguousarray(omega_ib_b, float)
    f = np.ascontiguousarray(f_ib_b, float)
    vb = np.zeros((n, 3)) if v_b is None else np.ascontiguousarray(v_b, float)
    if start is None:
        fm = f[: max(1, min(n_level, n))].mean(axis=0)
        roll0 = np.arctan2(-fm[1], -fm[2])
        pitch0 = np.arctan2(fm[0], np.hypot(fm[1], fm[2]))
    else:
        roll0, pitch0 = (float(a) for a in start)
    out = np.empty((n, 2))
    _run(t_s, w, f, vb, float(gain), roll0, pitch0, out)
    return out
