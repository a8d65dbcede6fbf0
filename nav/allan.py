"""Allan variance of a static IMU record and the paper's Table 1 from it (paper section 3.1).

The overlapping Allan deviation comes from allantools (``oadev``); this
module fits the IEEE Std 952 noise model to it and writes the table::

    sigma^2(tau) = N^2 / tau + (0.664 B)^2 + K^2 tau / 3

``N`` is the angle (velocity) random walk, root-PSD of the white noise;
``B`` the bias instability (the flicker floor is 0.664 B, IEEE 952 Annex C,
``sqrt(2 ln 2 / pi)``); ``K`` the rate random walk. The fit is a
non-negative least squares on ``sigma^2`` over octave-spaced cluster times,
weighted by the confidence of each point (the number of clusters), so the
white-noise tail does not pull the floor up as reading the minimum would.

Table 1's rows per axis: static bias (the mean), sd (of the raw samples),
random walk (ARW in deg/sqrt(h), VRW in m/s/sqrt(h)) and bias instability
(deg/h, m/s^2). :func:`config_snippet` writes them as the ``[imu]`` TOML
table that :class:`nav.method2.Method2Config` reads as is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

BI_FACTOR = float(np.sqrt(2.0 * np.log(2.0) / np.pi))  # 0.664: flicker floor / bias instability
_DEG = np.pi / 180.0


#: allantools is an extra (it requires a documentation toolchain at run time)
INSTALL_HINT = "the Allan deviation needs allantools, which is not installed: pip install 'seatrial[allan]'"


class AllanError(Exception):
    """A record Allan variance cannot be computed on (too short, not at rest, no IMU)."""


@dataclass
class AllanCurve:
    """Overlapping Allan deviation of one axis.

    tau_s : (M,) cluster times, s
    adev : (M,) Allan deviation, in the unit of the samples
    adev_err : (M,) one-sigma error of adev
    n_clusters : (M,) number of clusters behind each point
    """

    tau_s: np.ndarray
    adev: np.ndarray
    adev_err: np.ndarray
    n_clusters: np.ndarray


@dataclass
class NoiseFit:
    """IEEE 952 coefficients of one axis (SI: N in unit*sqrt(s), B in unit, K in unit/sqrt(s))."""

    random_walk: float
    bias_instability: float
    rate_random_walk: float
    static_bias: float
    sd: float


def allan_deviation(samples, rate_hz: float, taus="octave") -> AllanCurve:
    """Overlapping Allan deviation of a rate record (rad/s or m/s^2 samples at ``rate_hz``).

    ``taus``: "octave" (cluster times doubling from one sample) or an array of seconds.
    """
    try:
        import allantools
    except ImportError:
        raise AllanError(INSTALL_HINT) from None

    x = np.asarray(samples, dtype=float)
    if x.ndim != 1 or x.size < 100:
        raise AllanError(f"Allan variance needs at least 100 samples of one axis, got {x.size}")
    if not np.all(np.isfinite(x)):
        raise AllanError("the record has NaN or infinite samples")
    tau, ad, ade, ns = allantools.oadev(x, rate=float(rate_hz), data_type="freq", taus=taus)
    keep = np.isfinite(ad) & (ad > 0) & (ns >= 3)
    return AllanCurve(np.asarray(tau)[keep], np.asarray(ad)[keep], np.asarray(ade)[keep], np.asarray(ns)[keep])


def fit_noise(curve: AllanCurve, samples=None, tau_min_s: float = 0.05, duration_s: float | None = None) -> NoiseFit:
    """Fit N, B, K to an Allan curve (non-negative least squares on sigma^2, weighted).

    Points beyond a ninth of the record (fewer than nine independent
    clusters) are left out; each point is weighted by ``sqrt(T / tau)``, the
    square root of its number of independent clusters, relative to its own
    value (the relative error of an Allan variance estimate, IEEE 952 Eq. C.14
    family). ``duration_s`` defaults to the longest cluster time times 2.
    """
    from scipy.optimize import nnls

    tau = curve.tau_s
    T = float(duration_s) if duration_s else float(tau.max()) * 2.0
    sel = (tau >= tau_min_s) & (tau <= T / 9.0)
    if np.count_nonzero(sel) < 4:
        raise AllanError("too few cluster times for a noise fit: record longer")
    tau, av = tau[sel], curve.adev[sel] ** 2
    w = np.sqrt(T / tau) / av
    A = np.column_stack([1.0 / tau, np.full_like(tau, BI_FACTOR**2), tau / 3.0])
    coef, _ = nnls(A * w[:, None], av * w)
    n2, b2, k2 = coef
    x = None if samples is None else np.asarray(samples, dtype=float)
    return NoiseFit(
        random_walk=float(np.sqrt(n2)),
        bias_instability=float(np.sqrt(b2)),
        rate_random_walk=float(np.sqrt(k2)),
        static_bias=float(np.mean(x)) if x is not None else float("nan"),
        sd=float(np.std(x)) if x is not None else float("nan"),
    )


def table1(omega_ib_b, f_ib_b, rate_hz: float, lat_rad: float | None = None, height_m: float = 0.0) -> dict:
    """The paper's Table 1 from a static record, per sensor and axis, plus the curves.

    Parameters
    ----------
    omega_ib_b : (N, 3) gyro samples, rad/s
    f_ib_b : (N, 3) accelerometer samples, m/s^2
    rate_hz : sample rate
    lat_rad, height_m : where the bench stands (WGS-84 gravity for the accelerometer
        static bias; 9.80665 m/s^2 without a latitude). The record is taken as level.

    Returns
    -------
    dict: ``gyro`` and ``accel`` -> per quantity a list of three axis values,
    in the units a person reads (gyro: static_bias_deg_s, sd_deg_s,
    random_walk_deg_rth, bias_instability_deg_h, rate_random_walk_deg_h_rth;
    accel: static_bias_mps2, sd_mps2, random_walk_mps_rth,
    bias_instability_mps2, rate_random_walk_mps2_rth); ``curves``: sensor ->
    list of three :class:`AllanCurve` (SI); ``duration_s``, ``rate_hz``.
    """
    w = np.asarray(omega_ib_b, dtype=float)
    f = np.asarray(f_ib_b, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3 or f.shape != w.shape:
        raise ValueError("omega_ib_b and f_ib_b must both be (N, 3)")
    out: dict = {"rate_hz": float(rate_hz), "duration_s": w.shape[0] / float(rate_hz), "curves": {}}
    for name, data in (("gyro", w), ("accel", f)):
        curves, fits = [], []
        for j in range(3):
            c = allan_deviation(data[:, j], rate_hz)
            curves.append(c)
            fits.append(fit_noise(c, data[:, j], duration_s=out["duration_s"]))
        out["curves"][name] = curves
        if name == "gyro":
            out[name] = {
                "static_bias_deg_s": [ft.static_bias / _DEG for ft in fits],
                "sd_deg_s": [ft.sd / _DEG for ft in fits],
                "random_walk_deg_rth": [ft.random_walk / _DEG * 60.0 for ft in fits],
                "bias_instability_deg_h": [ft.bias_instability / _DEG * 3600.0 for ft in fits],
                "rate_random_walk_deg_h_rth": [ft.rate_random_walk / _DEG * 3600.0 * 60.0 for ft in fits],
            }
        else:
            # a level accelerometer at rest reads (0, 0, -g): its static bias is the mean minus that
            out[name] = {
                "static_bias_mps2": [float(v) for v in _accel_bias(data.mean(axis=0), lat_rad, height_m)],
                "sd_mps2": [ft.sd for ft in fits],
                "random_walk_mps_rth": [ft.random_walk * 60.0 for ft in fits],
                "bias_instability_mps2": [ft.bias_instability for ft in fits],
                "rate_random_walk_mps2_rth": [ft.rate_random_walk * 60.0 for ft in fits],
            }
    return out


def _accel_bias(mean_f, lat_rad: float | None = None, height_m: float = 0.0):
    """Static accelerometer bias of a level record: the mean minus the specific force of gravity.

    A level IMU at rest reads ``f = (0, 0, -g)``; with the latitude known the
    WGS-84 normal gravity is used, else 9.80665.
    """
    from nav.earth import gravity

    g = float(gravity(lat_rad, height_m)) if lat_rad is not None else 9.80665
    return np.asarray(mean_f, dtype=float) - np.array([0.0, 0.0, -g])


def config_snippet(table: dict, source: str = "") -> str:
    """The ``[imu]`` TOML table for Method 2 (keys as the scenario files name them)."""

    def vec(v):
        return "[" + ", ".join(f"{x:.6g}" for x in v) + "]"

    lines = [
        "# IMU noise from `seatrial allan`" + (f" on {source}" if source else ""),
        "# (paper Table 1). Method 2 takes this as is: seatrial replay --method2-config FILE",
        "[imu.gyro]",
        f"static_bias_deg_s = {vec(table['gyro']['static_bias_deg_s'])}",
        f"sd_deg_s = {vec(table['gyro']['sd_deg_s'])}",
        f"random_walk_deg_rth = {vec(table['gyro']['random_walk_deg_rth'])}",
        f"bias_instability_deg_h = {vec(table['gyro']['bias_instability_deg_h'])}",
        f"rate_random_walk_deg_h_rth = {vec(table['gyro']['rate_random_walk_deg_h_rth'])}",
        "[imu.accel]",
        f"static_bias_mps2 = {vec(table['accel']['static_bias_mps2'])}",
        f"sd_mps2 = {vec(table['accel']['sd_mps2'])}",
        f"random_walk_mps_rth = {vec(table['accel']['random_walk_mps_rth'])}",
        f"bias_instability_mps2 = {vec(table['accel']['bias_instability_mps2'])}",
        f"rate_random_walk_mps2_rth = {vec(table['accel']['rate_random_walk_mps2_rth'])}",
    ]
    return "\n".join(lines) + "\n"


def plot(table: dict, path, title: str = "") -> None:
    """Log-log Allan deviation of every axis, with the fitted model, as PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    for ax, (name, unit, scale) in zip(axes, (("gyro", "deg/h", 3600.0 / _DEG), ("accel", "m/s^2", 1.0))):
        for j, (axis, color) in enumerate(zip("xyz", ("tab:red", "tab:green", "tab:blue"))):
            c = table["curves"][name][j]
            ax.loglog(c.tau_s, c.adev * scale, "o-", ms=3, color=color, label=f"{axis}")
            ft = fit_noise(c, duration_s=table["duration_s"])
            model = np.sqrt(ft.random_walk**2 / c.tau_s + (BI_FACTOR * ft.bias_instability) ** 2
                            + ft.rate_random_walk**2 * c.tau_s / 3.0)
            ax.loglog(c.tau_s, model * scale, "--", color=color, lw=1, alpha=0.7)
        ax.set_xlabel("cluster time tau (s)")
        ax.set_ylabel(f"Allan deviation ({unit})")
        ax.set_title(f"{name} (dashed: IEEE 952 fit)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
