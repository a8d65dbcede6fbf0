"""The measurement kinds of Method 2: their registry, their aid arrays, and the one dispatcher the kernel calls.

Each kind is a row of :data:`KINDS` (its id, its order among the kinds closed
by one IMU sample, the status it gets when unusable) and a branch of
:func:`measure`, which calls the kind's model in :mod:`nav.measurements` and
returns ``(nu, H, R, ok)`` and writes ``extra``:

* ``nu`` (m,) innovation ``z - h(x)``, ``H`` (m, 21), ``R`` (m, m), as every
  model of :mod:`nav.measurements` returns (pyins ``compute_matrices``);
* ``ok`` False when the measurement cannot be used (no bottom lock, NaN);
* ``extra`` (3,), given by the kernel and written here (no allocation per
  event): a value the trace wants from the nominal state just before this update (the INS body velocity at a DVL ping, the INS heading at a
  gyrocompass reading), NaN where a kind has none.

The kernel then gates, updates and records every kind the same way
(:func:`nav.method2.kernel.gated_update`). The arrays a kind reads live in
:class:`Aids`, indexed by the event's row. Adding a kind: its model file in
``nav/measurements/``, a row in :data:`KINDS`, its arrays in :class:`Aids`,
a branch here, and its times in :func:`nav.method2.runner.init`'s event list.
"""

from __future__ import annotations

from collections import namedtuple

import numpy as np
from numba import njit

from nav.error_model import mv3
from nav.measurements.attitude import roll_pitch_model
from nav.measurements.dvl import dvl_model
from nav.measurements.gnss import position_model, velocity_model
from nav.measurements.gyrocompass import heading_model
from nav.measurements.surface import surface_model
from nav.strapdown import cross

#: kind ids (the event table's ``kind`` column)
GNSS_POSITION, GNSS_VELOCITY, DVL, SURFACE, HEADING, ATTITUDE = range(6)

Kind = namedtuple("Kind", "name order unusable_status")
#: per kind id: name, order among the events one IMU sample closes (the surface constraint follows each DVL
#: ping: same order, after it), the status code when the model says the measurement cannot be used
KINDS = (
    Kind("gnss_position", 0, 4),
    Kind("gnss_velocity", 1, 4),
    Kind("dvl", 2, 2),            # 2: no bottom lock
    Kind("surface", 2, 4),
    Kind("heading", 3, 4),
    Kind("attitude", 4, 4),
)
N_KINDS = len(KINDS)

#: status codes of a measurement in the trace (HELD: a DVL record the same as the one before it, not a new ping)
APPLIED, REJECTED, NO_LOCK, NOT_SEEN, UNUSABLE, REOPENED, HELD = 0, 1, 2, 3, 4, 5, 6

#: the measurements and their parameters, one field group per kind (rows index the event table's ``row``)
Aids = namedtuple("Aids", [
    "gp_llh", "gp_sd", "r_ant",                              # GNSS position (n, 3) rad, rad, m; sd (n, 3) m; lever arm m
    "gv_v", "gv_sd",                                         # GNSS velocity (n, 3) m/s and sd
    "dv_v", "dv_ok", "r_dvl", "mis_rp", "dvl_sd", "n_axes",  # DVL v_d (n, 3), usable (n,), lever arm, roll/pitch mount
    "h_ref", "sd_h", "sd_vd",                                # sea surface: height m, sd m, vertical velocity sd m/s
    "hd_psi", "hd_sd",                                       # gyrocompass heading (n,) rad, sd rad
    "at_rp", "at_sd",                                        # roll, pitch (n, 2) rad, sd rad
    "gate", "reopen_n", "unusable",                          # per kind: chi-square gate, DVL-style reopening, status
    "skip_held",                                             # DVL: a record equal to the one before it is not taken
])


@njit(cache=True)
def held(kind, row, aids):
    """Whether event (kind, row) is a DVL record that repeats the record before it in every axis: a held reading.

    A DVL's noise makes two pings' velocities equal in all three axes with
    probability nil (even at PD0's 1 mm/s resolution); equal, the record is
    the last reading held by whatever wrote the data (a display read by eye
    and transcribed at 1 Hz, a repeater or logger at a rate above the
    ping rate), not a new measurement. Taken as one, its error (the same as
    the one before's) would count twice as independent: on tokyo-bay (a
    reading every 1.5 s, held at 1 Hz) the DVL innovations' lag-1
    autocorrelation was 0.34 and 0.52 and the heading over-confident.
    """
    if kind != DVL or not aids.skip_held or row == 0:
        return False
    for j in range(3):
        if not aids.dv_v[row, j] == aids.dv_v[row - 1, j]:
            return False
    return True


@njit(cache=True)
def measure(kind, row, aids, C_nb, v, lat, lon, h, xe, w_nb, extra):
    """``(nu, H, R, ok)`` of event (kind, row) at the nominal state, ``extra`` (3,) written; see the module docstring.

    ``C_nb`` (3, 3), ``v`` (3,) m/s, ``lat``, ``lon`` rad, ``h`` m, ``xe`` (10,)
    the estimated biases, DVL mount and z gyro scale factor, ``w_nb`` (3,) rad/s the body rate
    relative to n (for lever arms).
    """
    extra[:] = np.nan
    if kind == GNSS_POSITION:
        p = aids.gp_llh[row]
        nu, H, R, ok = position_model(p[0], p[1], p[2], aids.gp_sd[row], lat, lon, h, C_nb, aids.r_ant)
    elif kind == GNSS_VELOCITY:
        nu, H, R, ok = velocity_model(aids.gv_v[row], aids.gv_sd[row], v, C_nb, w_nb, aids.r_ant)
    elif kind == DVL:  # paper Eq. 38-40; the yaw misalignment and scale factor are states
        mis = np.array([aids.mis_rp[0], aids.mis_rp[1], xe[8]])
        nu, H, R, ok = dvl_model(aids.dv_v[row], C_nb, v, w_nb, aids.r_dvl, xe[7], mis, aids.dvl_sd, aids.n_axes)
        u = mv3(C_nb.T.copy(), v) + cross(w_nb, aids.r_dvl)  # C layout: mv3 compiles once
        for j in range(3):
            extra[j] = u[j]
        if not aids.dv_ok[row]:
            ok = False
        if not ok:
            nu[:] = np.nan
    elif kind == SURFACE:
        nu, H, R, ok = surface_model(aids.h_ref, aids.sd_h, aids.sd_vd, h, v[2])
    elif kind == HEADING:
        nu, H, R, ok = heading_model(aids.hd_psi[row], aids.hd_sd, C_nb, xe[6])
        extra[0] = np.arctan2(C_nb[1, 0], C_nb[0, 0])
    else:  # ATTITUDE
        nu, H, R, ok = roll_pitch_model(aids.at_rp[row, 0], aids.at_rp[row, 1], aids.at_sd, C_nb)
    return nu, H, R, ok
