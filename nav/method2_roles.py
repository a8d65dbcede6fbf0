"""TRANSITIONAL: the roles of Method 2's trace series, until Method 2's own trace code declares them.

Method 2 (nav/method2.py, being split into a package on another branch) adds
its series without a role; viz draws a series by its role only (nav.trace),
so without this its sd bands, rejected-epoch markers and NIS/NEES bounds would
be plain lines. At the merge, pass these as ``role=``/``of=``/``panel=`` to
Method 2's own ``trace.add`` calls and delete this module and its one call in
:func:`nav.replay.replay`. Series are declared by Method 2's exact names and
only when present: nothing is inferred from a name's shape.
"""

from __future__ import annotations

from scipy.stats import chi2

from nav.trace import Trace

#: name -> (role, of, panel)
_ROLES: dict[str, tuple[str, str | None, str | None]] = {
    "bias/gyro_rad_s": ("estimate", None, "bias"),
    "bias/gyro_sd_rad_s": ("sd", "bias/gyro_rad_s", None),
    "bias/accel_mps2": ("estimate", None, "bias"),
    "bias/accel_sd_mps2": ("sd", "bias/accel_mps2", None),
    "bias/gyrocompass_rad": ("estimate", None, "bias"),
    "bias/gyrocompass_sd_rad": ("sd", "bias/gyrocompass_rad", None),
    "dvl_mount/scale_error_sd": ("sd", "dvl_mount/scale_error", None),
    "dvl_mount/misalignment_yaw_sd_rad": ("sd", "dvl_mount/misalignment_yaw_rad", None),
    "covariance/sd": ("sd", None, None),
    "smoother/position_sd_m": ("sd", None, None),
    "dvl/innovation_sd_mps": ("sd", "dvl/innovation_mps", None),
    "dvl/rejected": ("marker", "dvl/nis", None),
    "velocity_b/reference_mps": ("truth", "velocity_b/ins_mps", None),
}
#: statistic -> degrees of freedom of its chi-square bounds (None: the DVL's axes, from its innovation)
_STATISTICS = {"dvl/nis": None, "gnss/position_nis": 3, "gnss/velocity_nis": 3, "heading/nis": 1,
               "consistency/nees_nav": 9}


def declare_method2_roles(trace: Trace) -> Trace:
    """Declare the roles of the Method 2 series ``trace`` holds (in place); returns it."""
    for name, (role, of, panel) in _ROLES.items():
        if name in trace and (of is None or of in trace):
            trace.declare(name, role, of=of, panel=panel)
    for name, dof in _STATISTICS.items():
        if name not in trace:
            continue
        if dof is None:
            inn = trace.series.get("dvl/innovation_mps")
            dof = None if inn is None or inn.values.ndim != 2 else inn.values.shape[1]
        bounds = None if dof is None else (float(chi2.ppf(0.025, dof)), float(chi2.ppf(0.975, dof)))
        trace.declare(name, "statistic", bounds=bounds)
    if "consistency/nees" in trace:
        trace.declare("consistency/nees", "statistic")
    return trace
