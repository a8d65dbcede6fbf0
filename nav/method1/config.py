"""Method 1's configuration: the defaults (each stage's keys and the method's own) and their checks. See :mod:`nav.method1`."""

from __future__ import annotations

import numpy as np

from nav import direction_kf, dzupt, slip, speed_kf


DEG = np.pi / 180.0


NAME = "method1"


class Method1Error(Exception):
    """The trial cannot be navigated by Method 1 (missing streams, no GNSS before the outage)."""


DEFAULTS: dict = {
    **direction_kf.DEFAULTS,
    **dzupt.DEFAULTS,
    **speed_kf.DEFAULTS,
    **slip.DEFAULTS,
    "drift": "auto",
    "crab_update": False,
    "current": "vector",
    "current_window_s": 300.0,
    "current_track": True,
    "ship_model_window_s": 120.0,
    "ship_model_margin": 0.1,
    "velocity": "auto",
    "alignment": "epochs",
    "align_epochs_s": 60.0,
    "yaw_rate": "euler",
    "gravity_compensation": True,
    "levelling_bias": True,
    "complementary_gain": 0.001,
    "levelling_accel_s": 3.0,
    "align_window_s": 10.0,
    "gnss_leg_s": 3600.0,
    "dvl_interp_max_gap_s": 5.0,
    "initial_bias_rad_s": None,
    "temperature_range_c": 3.0,
    "trace_rate_hz": 10.0,
    "dvl_device": "dvl",
    "gnss_device": "gnss",
}


def _config(config: dict | None) -> dict:
    cfg = dict(DEFAULTS)
    for k, v in (config or {}).items():
        if k not in DEFAULTS:
            raise ValueError(f"method1: unknown config key {k!r}")
        cfg[k] = _checked(k, v, DEFAULTS[k])
    if cfg["dzupt_average"] not in ("leg", "window"):
        raise ValueError(f"method1: dzupt_average must be 'leg' or 'window', not {cfg['dzupt_average']!r}")
    if cfg["current"] not in ("vector", "crab"):
        raise ValueError(f"method1: current must be 'vector' or 'crab', not {cfg['current']!r}")
    for key, allowed in (("velocity", ("auto", "kf", "dvl")), ("alignment", ("epochs", "direction")),
                         ("yaw_rate", ("euler", "body_z"))):
        if cfg[key] not in allowed:
            raise ValueError(f"method1: {key} must be {', '.join(map(repr, allowed[:-1]))} or {allowed[-1]!r}, "
                             f"not {cfg[key]!r}")
    if cfg["gnss_leg_s"] < 0:
        raise ValueError(f"method1: gnss_leg_s must be >= 0 (0: the whole GNSS leg), not {cfg['gnss_leg_s']!r}")
    if cfg["drift"] not in ("auto", "model", "dvl"):
        raise ValueError(f"method1: drift must be 'auto', 'model' or 'dvl', not {cfg['drift']!r}")
    return cfg


def _checked(key: str, value, default):
    """A config value of the default's kind (a typo like slip=maybe must not read as true)."""
    if isinstance(default, bool):
        if not isinstance(value, (bool, np.bool_)):
            raise ValueError(f"method1: {key} must be true or false, not {value!r}")
        return bool(value)
    number = isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, (bool, np.bool_))
    if isinstance(default, (int, float)) or default is None:
        if value is None and default is None:
            return None
        if not number or not np.isfinite(value):
            raise ValueError(f"method1: {key} must be a number, not {value!r}")
        return float(value) if isinstance(default, float) or default is None else value
    if isinstance(default, str) and not isinstance(value, str):
        raise ValueError(f"method1: {key} must be a string, not {value!r}")
    return value
