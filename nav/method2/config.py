"""Method 2's configuration: :class:`Method2Config`, :class:`Method2Error`, and where a device's mounting is read.

SI units and radians inside; ``*_deg`` fields are degrees for a person.
"""

from __future__ import annotations

import pathlib
import tomllib
from dataclasses import asdict, dataclass, fields, replace

import numpy as np

#: DVL misalignment (roll, pitch, yaw of d from b, deg) when the trial's metadata has no DVL mount:


class Method2Error(Exception):
    """A trial Method 2 cannot run on (no IMU, cannot align, bad configuration)."""


# ------------------------------------------------------------------------ configuration


@dataclass
class Method2Config:
    """Parameters of Method 2. SI units and radians (``*_deg`` fields are degrees for a person).

    The IMU block is in the form of the paper's Table 1 as ``seatrial allan`` writes it (its
    TOML snippet loads with :meth:`from_toml`); the bias correlation times are
    Table 2's role (first-order Gauss-Markov). The default figures are the
    ``industrial-mems`` grade's (tokyo-bay-clean's IMU), not the paper's
    Table 1 (tokyo-bay's, which that dataset states: :func:`resolve_imu_noise`).
    """

    # IMU noise (Table 1): root-PSD, per axis x, y, z
    gyro_arw_deg_rth: tuple = (0.30, 0.32, 0.28)           # deg/sqrt(h)
    accel_vrw_mps_rth: tuple = (0.050, 0.050, 0.060)      # m/s/sqrt(h)
    gyro_bias_instability_deg_h: tuple = (3.5, 4.0, 3.0)  # deg/h (GM steady-state sd)
    accel_bias_instability_mps2: tuple = (0.0004, 0.0004, 0.0006)
    gyro_static_bias_deg_s: tuple = (0.2, 0.2, 0.2)       # initial bias uncertainty, deg/s
    accel_static_bias_mps2: tuple = (0.05, 0.05, 0.05)    # initial bias uncertainty, m/s^2
    # Gauss-Markov correlation times (Table 2's role), s
    gyro_bias_tau_s: tuple = (600.0, 600.0, 600.0)
    accel_bias_tau_s: tuple = (600.0, 600.0, 600.0)
    #: rate random walk (bias random walk): white noise driving the bias besides its Gauss-Markov part,
    #: deg/h/sqrt(h) and m/s^2/sqrt(h); zero for the paper's IMU
    gyro_rate_random_walk_deg_h_rth: tuple = (0.0, 0.0, 0.0)
    accel_rate_random_walk_mps2_rth: tuple = (0.0, 0.0, 0.0)
    #: the z gyro's scale-factor error (nav.error_model state 18), a random constant of this initial sd, ppm;
    #: 0 leaves it out. 10,000 ppm: a MEMS gyro, the top of Groves' (2nd ed., section 4.4.2) 10^-4 to 10^-2
    #: (the paper's IMU is consumer grade); a grade of nav/imu_grades/ or an [imu] table's gyro
    #: scale_factor_sd_ppm sets its own (navigation FOG 100 ppm); the paper preset sets 0, as the paper did
    gyro_scale_factor_sd_ppm: float = 10000.0
    #: the x and y gyros' sensitivity to the z rate (nav.error_model states 19, 20: axis non-orthogonality,
    #: cross-axis sensitivity, and what a g-sensitivity to the centripetal acceleration adds in a turn), random
    #: constants of this initial sd, mrad; 0 leaves them out. 3 mrad (0.17 deg): a MEMS module's axes aligned to
    #: 0.1-0.2 deg (Groves 2nd ed., section 4.4.2, gives 10^-4 to 10^-2 for MEMS cross-coupling; the top, a bare
    #: consumer part's 1-2 % cross-axis sensitivity, is the consumer-mems grade's 10 mrad). With 10 mrad by default
    #: the two states took up a missing 9 m antenna lever arm (22 mrad) on tests/test_method2_robustness.py's
    #: trial, where the NIS monitor alone then no longer held the filter. Per grade in nav/imu_grades/
    #: (tactical 1, navigation FOG 0.1). "estimate" corrects them; "consider" only carries them in the
    #: covariance (Schmidt-Kalman: never corrected, their uncertainty allowed for)
    gyro_cross_coupling_sd_mrad: float = 3.0
    gyro_cross_coupling: str = "estimate"
    #: the IMU bias error models: "constant+random-walk" (the turn-on bias a random constant of the static-bias
    #: sd, the in-run wander a random walk driven by the Gauss-Markov process's PSD 2 sd^2 / tau, plus any rate
    #: random walk) or "gauss-markov" (the whole bias error first-order Gauss-Markov: its variance decays from the
    #: turn-on sd to the bias instability's within a few tau). The accelerometers' turn-on bias is never seen
    #: apart at sea (on a level ship the DVL and GNSS see it only with the tilt and the gyros' coupling to the z
    #: rate), so a decaying model makes the filter believe a bias nothing observed; the gyros' is observed in the
    #: GNSS leg (x, y through the tilt, z through the heading), and their random walk over an hour's outage let
    #: the heading wander (docs/method2.md, "What makes tokyo-bay overconfident")
    accel_bias_model: str = "constant+random-walk"
    gyro_bias_model: str = "gauss-markov"
    #: a named IMU grade (a file of nav/imu_grades/: "consumer-mems", "industrial-mems", "tactical",
    #: "navigation-fog") whose noise replaces the IMU fields above that this configuration leaves at their
    #: defaults; None: the dataset's ``imu_grade`` metadata when it gives one, else the fields above
    imu_grade: str | None = None
    #: GM steady-state sd = factor x bias instability. A single Gauss-Markov
    #: process stands in for flicker noise; 3x on the accelerometers brings the
    #: 15-state NEES of the simulated trial from ~6x to ~2.5x its dof without
    #: costing accuracy (docs/method2.md)
    gyro_bias_gm_sd_factor: float = 1.0
    accel_bias_gm_sd_factor: float = 3.0
    # DVL
    dvl_sd_mps: tuple = (0.11, 0.11, 0.05)
    dvl_axes: int = 2
    dvl_gate_probability: float = 0.999
    #: after this long of DVL pings in a row rejected by the gate (s; 0 disables) the filter, not the DVL,
    #: is taken to have diverged: the next ping is taken with the velocity covariance re-initialized
    dvl_gate_reopen_s: float = 10.0
    #: a DVL record equal in every axis to the one before it is a held reading (a display transcribed at a rate
    #: above its reading rate, a repeater), not a new ping: not taken (status "held", summary ``dvl_held``);
    #: False takes every record (the paper preset, as the paper did)
    dvl_skip_held: bool = True
    estimate_dvl_scale: bool = True
    dvl_scale_sd: float = 0.01
    dvl_scale_rw: float = 1e-6                              # 1/sqrt(s)
    estimate_dvl_misalignment: bool = True
    dvl_misalignment_sd_deg: float = 1.0
    dvl_misalignment_rw_deg_rth: float = 0.001             # deg/sqrt(h)
    #: overrides the trial's mounting when set (m; deg roll, pitch, yaw of d from b)
    dvl_lever_arm_m: tuple | None = None
    dvl_misalignment_deg: tuple | None = None
    # GNSS (alignment leg)
    gnss_lever_arm_m: tuple | None = None
    gnss_position_sd_min_m: float = 0.05
    gnss_velocity_sd_mps: float = 0.02
    gnss_gate_probability: float = 0.999999
    # gyrocompass heading aid (beyond the paper)
    heading_aid: str = "none"                               # "none" or "gyrocompass"
    gyrocompass_sd_deg: float = 0.1
    gyrocompass_bias_sd_deg: float = 0.3
    gyrocompass_bias_tau_s: float = 3600.0
    gyrocompass_rate_hz: float = 1.0
    gyrocompass_gate_probability: float = 0.9999
    # roll and pitch
    roll_pitch: str = "ekf"                                 # "ekf" or "complementary"
    complementary_gain: float = 0.01
    complementary_sd_deg: float = 0.5
    complementary_rate_hz: float = 1.0
    # sea-surface constraint
    surface_constraint: bool = True
    surface_height_sd_m: float = 1.0
    surface_vertical_velocity_sd_mps: float = 0.3
    # alignment: wait (at most alignment_max_wait_s) for a GNSS epoch turning at most this fast
    alignment_max_turn_rate_deg_s: float = 2.0
    alignment_max_wait_s: float = 60.0
    # alignment check: warn at the outage start when the GNSS leg was shorter than this or the
    # filter's own heading sd is above this
    min_alignment_s: float = 120.0
    alignment_heading_sd_warn_deg: float = 1.0
    # innovation consistency monitor (nav/method2/monitor.py): each kind's NIS summed over windows of
    # nis_window_s against the chi-square bound at nis_probability; above it the covariance of the navigation
    # states and IMU biases, or the kind's R, is scaled by the mean NIS per dof (at most nis_max_inflation),
    # when that is at least nis_act_ratio; under it the window is only said
    nis_monitor: bool = True
    nis_window_s: float = 30.0
    nis_probability: float = 0.9999
    nis_max_inflation: float = 100.0
    nis_act_ratio: float = 3.0
    # initial uncertainty
    init_tilt_sd_deg: float = 2.0
    init_heading_sd_deg: float = 5.0
    init_velocity_sd_mps: float = 0.2
    # filter
    propagation_hz: float = 2.0
    output_hz: float = 10.0
    smooth: bool = False
    gnss_until_ns: int | None = None                        # extra cut, besides the outage start

    def validate(self) -> None:
        if self.heading_aid not in ("none", "gyrocompass"):
            raise ValueError(f"heading_aid must be 'none' or 'gyrocompass', got {self.heading_aid!r}")
        if self.roll_pitch not in ("ekf", "complementary"):
            raise ValueError(f"roll_pitch must be 'ekf' or 'complementary', got {self.roll_pitch!r}")
        if self.dvl_axes not in (2, 3):
            raise ValueError(f"dvl_axes must be 2 or 3, got {self.dvl_axes}")
        if not self.dvl_gate_reopen_s >= 0:
            raise ValueError(f"dvl_gate_reopen_s must be >= 0 (0 disables), got {self.dvl_gate_reopen_s}")
        if not (self.propagation_hz > 0 and self.output_hz > 0):
            raise ValueError("propagation_hz and output_hz must be positive")
        if self.imu_grade is not None and grade_key(self.imu_grade) not in imu_grades():
            raise ValueError(f"imu_grade must be one of {', '.join(imu_grades())}, got {self.imu_grade!r}")
        # a zero bias instability is a bias with no Gauss-Markov part (a constant plus its rate random walk)
        for name in ("gyro_rate_random_walk_deg_h_rth", "accel_rate_random_walk_mps2_rth", "gyro_bias_instability_deg_h",
                     "accel_bias_instability_mps2"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(v >= 0):
                raise ValueError(f"{name} must be three numbers >= 0, got {getattr(self, name)!r}")
        if self.gyro_cross_coupling not in ("estimate", "consider"):
            raise ValueError(f"gyro_cross_coupling must be 'estimate' or 'consider', got {self.gyro_cross_coupling!r}")
        for name in ("accel_bias_model", "gyro_bias_model"):
            if getattr(self, name) not in ("constant+random-walk", "gauss-markov"):
                raise ValueError(f"{name} must be 'constant+random-walk' or 'gauss-markov', got {getattr(self, name)!r}")
        if not (np.isfinite(self.gyro_cross_coupling_sd_mrad) and self.gyro_cross_coupling_sd_mrad >= 0):
            raise ValueError(f"gyro_cross_coupling_sd_mrad must be a number >= 0, got {self.gyro_cross_coupling_sd_mrad!r}")
        if not (np.isfinite(self.gyro_scale_factor_sd_ppm) and self.gyro_scale_factor_sd_ppm >= 0):
            raise ValueError(f"gyro_scale_factor_sd_ppm must be a number >= 0, got {self.gyro_scale_factor_sd_ppm!r}")
        for name in ("gyro_arw_deg_rth", "accel_vrw_mps_rth", "gyro_bias_tau_s", "accel_bias_tau_s", "dvl_sd_mps"):
            v = np.asarray(getattr(self, name), dtype=float)
            if v.shape != (3,) or not np.all(v > 0):
                raise ValueError(f"{name} must be three positive numbers, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, data: dict) -> Method2Config:
        """From a mapping; an ``[imu]`` table as ``seatrial allan`` writes it is accepted too."""
        data = dict(data)
        imu = data.pop("imu", None)
        if imu:
            data.update(_imu_table_to_fields(imu))
        data.pop("method2", None)
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ValueError(f"unknown Method 2 setting(s): {', '.join(unknown)}")
        for k, v in data.items():
            if isinstance(v, list):
                data[k] = tuple(v)
        cfg = cls(**data)
        cfg.validate()
        # the fields this mapping set, at their default value or not: a figure given is used as given, never
        # replaced by a grade's or the dataset's (resolve_imu_noise); not a field (asdict, ==, the JSON ignore it)
        cfg._given = frozenset(data)
        return cfg

    @classmethod
    def from_toml(cls, text_or_path) -> Method2Config:
        """From TOML text or a file: top-level keys, a ``[method2]`` table, and/or an ``[imu]`` table."""
        import os

        if isinstance(text_or_path, os.PathLike) or (isinstance(text_or_path, str) and "\n" not in text_or_path
                                                     and text_or_path.endswith(".toml")):
            with open(text_or_path, "rb") as fh:
                data = tomllib.load(fh)
        else:
            data = tomllib.loads(text_or_path)
        merged = dict(data.get("method2", {}))
        for k, v in data.items():
            if k != "method2":
                merged[k] = v
        return cls.from_dict(merged)

    def to_dict(self) -> dict:
        return asdict(self)


#: the ``[imu.gyro]`` keys of one number each (an ``[imu]`` table's and a grade's), and the config fields they set
_GYRO_SCALARS = {"scale_factor_sd_ppm": "gyro_scale_factor_sd_ppm", "cross_coupling_sd_mrad": "gyro_cross_coupling_sd_mrad"}


def _imu_table_to_fields(imu: dict) -> dict:
    """The ``[imu]`` table of ``seatrial allan``'s snippet, mapped onto config fields."""
    out = {}
    mapping = {
        ("gyro", "rate_random_walk_deg_h_rth"): "gyro_rate_random_walk_deg_h_rth",
        ("accel", "rate_random_walk_mps2_rth"): "accel_rate_random_walk_mps2_rth",
        ("gyro", "random_walk_deg_rth"): "gyro_arw_deg_rth",
        ("gyro", "bias_instability_deg_h"): "gyro_bias_instability_deg_h",
        ("gyro", "static_bias_deg_s"): "gyro_static_bias_deg_s",
        ("gyro", "bias_tau_s"): "gyro_bias_tau_s",
        ("accel", "random_walk_mps_rth"): "accel_vrw_mps_rth",
        ("accel", "bias_instability_mps2"): "accel_bias_instability_mps2",
        ("accel", "static_bias_mps2"): "accel_static_bias_mps2",
        ("accel", "bias_tau_s"): "accel_bias_tau_s",
    }
    for key, name in _GYRO_SCALARS.items():
        if key in imu.get("gyro", {}):
            out[name] = float(abs(float(imu["gyro"][key])))
    for (group, key), name in mapping.items():
        g = imu.get(group, {})
        if key in g:
            v = np.abs(np.asarray(g[key], dtype=float))
            if name.endswith(("static_bias_deg_s", "static_bias_mps2")):
                # a measured static bias is known only on this bench: its size is the uncertainty at sea
                v = np.maximum(v, 1e-3)
            out[name] = tuple(float(x) for x in v)
    return out


GRADES_DIR = pathlib.Path(__file__).resolve().parents[1] / "imu_grades"
#: the IMU noise fields a grade sets
IMU_FIELDS = ("gyro_arw_deg_rth", "accel_vrw_mps_rth", "gyro_bias_instability_deg_h", "accel_bias_instability_mps2",
              "gyro_static_bias_deg_s", "accel_static_bias_mps2", "gyro_bias_tau_s", "accel_bias_tau_s",
              "gyro_rate_random_walk_deg_h_rth", "accel_rate_random_walk_mps2_rth",
              "gyro_scale_factor_sd_ppm", "gyro_cross_coupling_sd_mrad")


def _value(v):
    """A config IMU field as a list (per-axis tuples) or a float (the scalar ones), for comparing and the summary."""
    return [float(x) for x in v] if isinstance(v, (tuple, list, np.ndarray)) else float(v)


def imu_grades() -> list[str]:
    """The names of the IMU grades in nav/imu_grades/ (file stems)."""
    return sorted(p.stem for p in GRADES_DIR.glob("*.toml"))


def grade_key(name: str) -> str:
    """A grade's file stem from how a person writes it ("navigation FOG" -> "navigation-fog")."""
    return str(name).strip().lower().replace(" ", "-").replace("_", "-")


def load_imu_grade(name: str) -> dict:
    """The IMU noise fields of a named grade (nav/imu_grades/NAME.toml, an ``[imu]`` table as ``seatrial allan``'s)."""
    path = GRADES_DIR / f"{grade_key(name)}.toml"
    if not path.is_file():
        raise ValueError(f"unknown IMU grade {name!r} (known: {', '.join(imu_grades())})")
    with open(path, "rb") as fh:
        imu = tomllib.load(fh)["imu"]
    out = {}
    for group, names in (("gyro", ("random_walk_deg_rth", "bias_instability_deg_h", "bias_tau_s", "static_bias_deg_s",
                                   "rate_random_walk_deg_h_rth")),
                         ("accel", ("random_walk_mps_rth", "bias_instability_mps2", "bias_tau_s", "static_bias_mps2",
                                    "rate_random_walk_mps2_rth"))):
        for k in names:
            out[_GRADE_KEYS[group, k]] = tuple(float(x) for x in imu[group][k])
    for key, name in _GYRO_SCALARS.items():
        if key in imu["gyro"]:
            out[name] = float(imu["gyro"][key])
    return out


_GRADE_KEYS = {("gyro", "random_walk_deg_rth"): "gyro_arw_deg_rth", ("gyro", "bias_instability_deg_h"): "gyro_bias_instability_deg_h",
               ("gyro", "bias_tau_s"): "gyro_bias_tau_s", ("gyro", "static_bias_deg_s"): "gyro_static_bias_deg_s",
               ("gyro", "rate_random_walk_deg_h_rth"): "gyro_rate_random_walk_deg_h_rth",
               ("accel", "random_walk_mps_rth"): "accel_vrw_mps_rth", ("accel", "bias_instability_mps2"): "accel_bias_instability_mps2",
               ("accel", "bias_tau_s"): "accel_bias_tau_s", ("accel", "static_bias_mps2"): "accel_static_bias_mps2",
               ("accel", "rate_random_walk_mps2_rth"): "accel_rate_random_walk_mps2_rth"}


def resolve_imu_noise(config: Method2Config, trial) -> tuple[Method2Config, dict]:
    """The configuration with its IMU noise settled, and what was used (``imu_noise`` summary).

    The grade is the configuration's ``imu_grade``, else the dataset's
    ``imu_grade`` metadata (e.g. an import mapping's ``[metadata]``); without
    a grade, the dataset's ``imu_noise`` metadata (the ``[imu]`` table of
    ``seatrial allan``: random walk, bias instability, rate random walk,
    static bias, per axis) when it has one. Their figures replace only the
    IMU fields the configuration leaves at their defaults: a field set
    explicitly (or by ``seatrial allan``'s table) wins, in a mapping
    (:meth:`Method2Config.from_dict`) even at the default's value (a rate
    random walk of 0 given is a constant bias, whatever the dataset states). The gyros' white
    noise that ``seatrial check`` measured on the record
    (``calibration.imu_noise``) raises the angle random walk to it where it
    is larger (unless the configuration sets the random walk).
    """
    info = getattr(trial, "info", None) or {}
    grade = config.imu_grade
    source = "configuration"
    if grade is None:
        given = info.get("imu_grade")
        if given:
            grade, source = str(given), "dataset metadata"
    default = Method2Config()
    given = getattr(config, "_given", frozenset())            # from_dict's: set, even at the default's value
    changed = [f for f in IMU_FIELDS if f in given or _value(getattr(config, f)) != _value(getattr(default, f))]
    used = {"grade": None, "source": "defaults (the industrial-mems grade's figures, tokyo-bay-clean's IMU)" if not changed else "configuration"}
    table = info.get("imu_noise")
    if grade is None and table:
        # the dataset states its IMU's noise (an [imu] table as `seatrial allan` writes it, e.g. an import
        # mapping's [metadata.imu_noise]): its figures, where the configuration leaves the defaults
        label = f"{getattr(trial, 'path', None) or 'trial'}: metadata imu_noise"
        try:
            values = _imu_table_to_fields(table) if isinstance(table, dict) else None
            trial_cfg = replace(config, **{k: v for k, v in (values or {}).items() if k not in changed})
            trial_cfg.validate()
        except (ValueError, TypeError) as exc:
            raise Method2Error(f"{label} is not an [imu] table of gyro and accel noise figures ({exc})") from None
        if not values:
            raise Method2Error(f"{label} is not an [imu] table of gyro and accel noise figures")
        config = trial_cfg
        used["source"] = "dataset metadata (imu_noise)" + (f", with {', '.join(changed)} from the configuration"
                                                          if changed else "")
    if grade is not None:
        try:
            values = load_imu_grade(grade)
        except ValueError as exc:
            raise Method2Error(f"{getattr(trial, 'path', None) or 'trial'}: {exc}") from None
        config = replace(config, **{k: v for k, v in values.items() if k not in changed})
        used = {"grade": grade, "source": source + (f", with {', '.join(changed)} from the configuration" if changed else "")}
    measured = ((info.get("calibration") or {}).get("imu_noise") or {}).get("gyro_arw_deg_rth")
    if measured is not None and "gyro_arw_deg_rth" not in changed:
        # the gyros' white noise measured on the record (seatrial check --apply): the samples carry at least
        # that much (vibration, quantization), whatever the grade's sensor alone has
        arw = np.maximum(np.asarray(config.gyro_arw_deg_rth, float), np.abs(np.asarray(measured, float)))
        config = replace(config, gyro_arw_deg_rth=tuple(float(x) for x in arw))
        used["gyro_arw_source"] = "measured on the record (seatrial check), where over the grade's"
    used.update({f: _value(getattr(config, f)) for f in IMU_FIELDS})
    return config, used


def resolve_dvl_noise(config: Method2Config, trial) -> tuple[Method2Config, dict]:
    """The DVL's sd: the configuration's where it differs from the default, else the dataset's ``dvl_sd_mps``
    metadata (e.g. an import mapping's ``[metadata]``: what the data's authors state), else the default."""
    default = Method2Config().dvl_sd_mps
    given = (getattr(trial, "info", None) or {}).get("dvl_sd_mps")
    if tuple(config.dvl_sd_mps) != tuple(default) or given is None:
        src = "configuration" if tuple(config.dvl_sd_mps) != tuple(default) else "default"
        return config, {"sd_mps": list(config.dvl_sd_mps), "source": src}
    sd = np.atleast_1d(np.asarray(given, dtype=float))
    sd = np.resize(sd, 3) if sd.size in (1, 3) else None
    if sd is None or not np.all(np.isfinite(sd)) or not np.all(sd > 0):
        raise Method2Error(f"{getattr(trial, 'path', None) or 'trial'}: metadata dvl_sd_mps must be one or three "
                           f"positive numbers (m/s), got {given!r}")
    return replace(config, dvl_sd_mps=tuple(float(x) for x in sd)), {"sd_mps": sd.tolist(), "source": "dataset metadata"}


#: dataset ``platform`` metadata values that mean a vehicle under water (no sea surface to hold it to)
UNDERWATER = ("underwater", "auv", "rov", "submarine", "submerged")


def resolve_platform(config: Method2Config, trial) -> tuple[Method2Config, str]:
    """The sea-surface constraint and DVL axes for the dataset's ``platform`` metadata, and a line saying so.

    The sea-surface constraint (height at the GNSS leg's median, vertical
    velocity zero) is a surface vessel's. A dataset whose ``platform``
    metadata names a vehicle under water (:data:`UNDERWATER`, e.g. an import
    mapping's ``[metadata] platform = "AUV"``) dives and climbs: there the
    constraint is off and the DVL's vertical velocity is used (3 axes), unless
    the configuration sets them otherwise than the defaults. A-KIT's AUV
    changes depth by 5 to 10 m in an outage of 200 s: held at the surface
    height its height was 4-5 m off with a 0.2 m sd.
    """
    given = str((getattr(trial, "info", None) or {}).get("platform") or "").strip().lower()
    default = Method2Config()
    if given not in UNDERWATER:
        return config, f"surface vessel{' (' + given + ')' if given else ''}: sea-surface constraint " \
                       f"{'on' if config.surface_constraint else 'off'}, DVL {config.dvl_axes} axes"
    changes = {}
    if config.surface_constraint == default.surface_constraint:
        changes["surface_constraint"] = False
    if config.dvl_axes == default.dvl_axes:
        changes["dvl_axes"] = 3
    config = replace(config, **changes)
    return config, (f"under water ({given}, dataset metadata): sea-surface constraint "
                    f"{'on' if config.surface_constraint else 'off'}, DVL {config.dvl_axes} axes")


def _device_mounting(trial, device: str) -> tuple[np.ndarray, np.ndarray]:
    """(lever_arm_m (3,), misalignment_rad (3,) roll/pitch/yaw of the device from b) from the trial metadata.

    The one place Method 2 reads a mounting: through ``nav.mounting``, the
    home both methods share, with its one stated default (at the IMU, axes
    along b) for a device the trial does not give (replay says so once).
    """
    from nav.mounting import MountingError, device_mounting

    try:
        m = device_mounting(trial, device)
    except MountingError as exc:
        raise Method2Error(str(exc)) from None
    return m.lever_arm_b, m.misalignment_rad
