"""``simulate``: a scenario and a seed in, every stream of a sea trial out, as numpy arrays."""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from schemas.streams import STREAMS
from sim import noise, sensors
from sim.errors import SimError
from sim.motion import Motion
from sim.scenario import Scenario, load_scenario, parse_utc_ns

#: the topic of each stream group, as in DESIGN.md's channel table (from the stream table)
TOPIC_OF = {spec.group: spec.topic for spec in STREAMS}

#: columns of each group as nav.dataset.load() gives them (the array contract; the stream table's loaded columns)
CONTRACT_COLUMNS = {spec.group: spec.loaded for spec in STREAMS}

#: longest trial simulated in one go (55 hours at 100 Hz, about 5 GB of arrays)
MAX_IMU_SAMPLES = 20_000_000

DEVICE_TOPICS = {"imu": "/imu", "dvl": "/dvl", "gnss": "/gnss/fix", "gyrocompass": "/heading",
                 "fog": "/attitude/reference", "depth": "/depth"}


@dataclass
class SimAnnotation:
    start_ns: int
    end_ns: int
    label: str
    text: str


@dataclass
class SimResult:
    """A simulated trial as arrays.

    Attributes
    ----------
    scenario : Scenario
        The scenario as simulated (overrides and ``ideal`` applied).
    seed : int
    start_ns, end_ns : int
        Trial span, ns since the Unix epoch (UTC); end is exclusive.
    outage_start_ns : int or None
        The marked GNSS outage start.
    streams : dict of group -> dict of column -> array
        Groups and columns as ``nav.dataset`` names them (``imu``, ``dvl``,
        ``gnss_fix``, ``gnss_vel``, ``heading``, ``attitude_ref``, ``depth``,
        ``truth``, ``truth_*_error``), each with ``t_ns`` (int64, sensor time
        of validity). Some groups carry extra truth columns beyond the
        contract (e.g. ``truth_dvl_error["v_d_true"]``). Under a time-jump
        attack (sim/attack.py) ``gnss_fix`` and ``gnss_vel`` also carry
        ``log_t_ns``, the receive time, when it differs from ``t_ns``; a
        jammed trial's ``gnss_fix`` carries ``invalid`` (lost fixes).
        With ``gnss.gsv_rate_hz`` > 0, ``gnss_gsv``: the satellites in view (``prn``, ``elevation_deg``,
        ``azimuth_deg``, ``cn0_dbhz``; (n, satellites) each, NaN C/N0: not tracked), written as GSV on /raw/gnss.
    imu_truth : dict of column -> array
        At every IMU sample: error-free ``omega_ib_b`` and ``f_ib_b`` (the
        exact interval means), ``gyro_bias_b``, ``accel_bias_b``,
        ``gyro_white_b``, ``accel_white_b``, true ``temperature_c``.
    annotations : list of SimAnnotation
    info : dict
        The ``seatrial.dataset`` metadata (vessel, sensors, mounting, origin,
        scenario, seed, outage_start_ns, ...).
    motion : sim.motion.Motion
        The continuous truth trajectory (evaluate it at any time).
    """

    scenario: Scenario
    seed: int
    start_ns: int
    end_ns: int
    outage_start_ns: int | None
    streams: dict[str, dict[str, np.ndarray]]
    imu_truth: dict[str, np.ndarray]
    annotations: list[SimAnnotation]
    info: dict[str, Any]
    motion: Motion = field(repr=False)

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) / 1e9

    def t_rel(self, group: str) -> np.ndarray:
        """Sample times of a group in s from the trial start."""
        return (self.streams[group]["t_ns"] - self.start_ns) / 1e9

    def as_trial(self):
        """A ``nav.dataset.Trial`` of the contract columns, without writing a file."""
        from nav.dataset import Annotation, Stream, Trial

        out = {}
        for group, cols in CONTRACT_COLUMNS.items():
            s = Stream()
            src = self.streams.get(group)
            s["t_ns"] = src["t_ns"] if src else np.zeros(0, dtype=np.int64)
            for c in cols:
                s[c] = src[c] if src else np.zeros(0)
            if src and "invalid" in src:  # a lost fix stays in the file, it is not a fix (as nav.dataset loads it)
                s = s.slice(~np.asarray(src["invalid"], dtype=bool))
            if len(s) and np.any(np.diff(s["t_ns"]) < 0):  # a time jump back: in time order, as loaded
                s = s.slice(np.argsort(s["t_ns"], kind="stable"))
            out[group] = s
        anns = [Annotation(a.start_ns, a.end_ns, a.label, a.text) for a in self.annotations]
        return Trial(streams=out, info=dict(self.info), annotations=anns, config_toml=self.scenario.text,
                     path=f"<sim {self.scenario.name} seed {self.seed}>")


def _grid(rate_hz: float, duration_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Sample times k / rate in [0, duration): (int64 ns offsets, float s)."""
    period_ns = int(round(1e9 / rate_hz))
    duration_ns = int(round(duration_s * 1e9))
    n = -(-duration_ns // period_ns)
    k = np.arange(n, dtype=np.int64)
    off = k * period_ns
    return off, off / 1e9


def simulate(
    scenario: str | os.PathLike | Scenario = "tokyo-bay",
    seed: int | None = None,
    duration_s: float | None = None,
    *,
    ideal: bool = False,
    overrides: Mapping[str, Any] | None = None,
    progress: Callable[[str, float], None] | None = None,
) -> SimResult:
    """Simulate a sea trial.

    Parameters
    ----------
    scenario : name, path or Scenario
        ``"tokyo-bay"`` (the paper's trial), ``"static"`` (IMU at rest), or a
        TOML file.
    seed : int, optional
        Random seed; the scenario's ``scenario.seed`` when None. The same
        seed gives the same trial, and a shorter trial is the exact beginning
        of a longer one.
    duration_s : float, optional
        Simulate only the first duration_s seconds (default: the scenario's).
    ideal : bool
        Zero every sensor error (noise, biases, scale, jumps, settle point)
        while keeping motion and mounting: for analytic tests.
    overrides : mapping of dotted key -> value
        Change scenario parameters, e.g. ``{"dvl.noise_mps": [0, 0, 0]}``.
    progress : callable(stage, fraction), optional
        Called as the simulation proceeds (fraction in [0, 1]).

    Raises
    ------
    sim.errors.ScenarioError
        Unknown or bad scenario. ``ValueError`` for bad arguments.
    """
    sc = load_scenario(scenario).with_overrides(overrides)
    if ideal:
        sc = sc.ideal()
    if seed is None:
        seed = int(sc.get("scenario.seed"))
    if not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    full = float(sc.get("scenario.duration_s"))
    if duration_s is None:
        duration_s = full
    duration_s = float(duration_s)
    if not (duration_s > 0 and np.isfinite(duration_s)):
        raise ValueError(f"duration must be a positive, finite number of seconds, got {duration_s}")
    if sc.get("imu.enabled") and duration_s * float(sc.get("imu.rate_hz")) > MAX_IMU_SAMPLES:
        raise ValueError(f"{duration_s:.0f} s at {sc.get('imu.rate_hz'):g} Hz is more than {MAX_IMU_SAMPLES:,} IMU samples "
                         "(about 250 bytes each in memory): simulate a shorter trial")
    report = progress or (lambda stage, frac: None)
    start_ns = parse_utc_ns(sc.get("scenario.start_utc"))
    seed = int(seed)

    report("vessel motion", 0.0)
    motion = Motion(sc, duration_s, noise.stream(seed, "sea.waves"))
    streams: dict[str, dict[str, np.ndarray]] = {}
    imu_truth: dict[str, np.ndarray] = {}
    draft = float(sc.get("vessel.draft_m"))

    def add(group_dict: dict, off: np.ndarray) -> None:
        for group, cols in group_dict.items():
            cols = dict(cols)
            cols["t_ns"] = start_ns + off
            streams[group] = cols

    if sc.get("imu.enabled"):
        report("IMU", 0.05)
        off, t = _grid(sc.get("imu.rate_hz"), duration_s)
        out = sensors.imu(motion, sc["imu"], t, seed)  # sample k: the mean over (t_k - dt, t_k]
        add({"imu": out["imu"]}, off)
        imu_truth = dict(out["imu_full_truth"])
        imu_truth["t_ns"] = start_ns + off
        # truth IMU error at its own (lower) rate, sampled from the full-rate bias
        eoff, et = _grid(sc.get("truth.imu_error_rate_hz"), duration_s)
        idx = np.clip(np.rint(et * sc.get("imu.rate_hz")).astype(np.int64), 0, max(len(t) - 1, 0))
        if len(t):
            add({"truth_imu_error": {"gyro_bias_b": imu_truth["gyro_bias_b"][idx],
                                     "accel_bias_b": imu_truth["accel_bias_b"][idx],
                                     "temperature_c": imu_truth["temperature_c"][idx]}}, eoff)
    report("DVL", 0.6)
    if sc.get("dvl.enabled"):
        off, t = _grid(sc.get("dvl.rate_hz"), duration_s)
        add(sensors.dvl(motion, sc["dvl"], draft, t, seed), off)
    if sc.get("gnss.enabled"):
        report("GNSS", 0.7)
        off, t = _grid(sc.get("gnss.rate_hz"), duration_s)
        add(sensors.gnss(motion, sc["gnss"], float(sc.get("vessel.geoid_separation_m")), t, seed), off)
        if float(sc.get("gnss.gsv_rate_hz")) > 0:
            off, t = _grid(sc.get("gnss.gsv_rate_hz"), duration_s)
            add({"gnss_gsv": sensors.gnss_gsv(sc["gnss"], t, seed)}, off)
    if sc.get("gyrocompass.enabled"):
        report("gyrocompass", 0.8)
        off, t = _grid(sc.get("gyrocompass.rate_hz"), duration_s)
        add(sensors.gyrocompass(motion, sc["gyrocompass"], t, seed), off)
    if sc.get("fog.enabled"):
        report("FOG", 0.85)
        off, t = _grid(sc.get("fog.rate_hz"), duration_s)
        add(sensors.fog(motion, sc["fog"], t, seed), off)
    if sc.get("depth.enabled"):
        off, t = _grid(sc.get("depth.rate_hz"), duration_s)
        add(sensors.depth(motion, sc["depth"], draft, t, seed), off)
    from sim import attack

    attack_truth = attack.apply(sc, streams, start_ns, duration_s, seed)
    report("truth", 0.9)
    off, t = _grid(sc.get("truth.pose_rate_hz"), duration_s)
    add({"truth": truth_pose(motion, t, draft)}, off)

    outage_s = float(sc.get("scenario.outage_start_s"))
    outage_ns = start_ns + int(round(outage_s * 1e9)) if 0.0 <= outage_s < duration_s else None
    annotations = _annotations(motion, start_ns, duration_s, outage_ns, outage_s)
    if attack_truth is not None:
        annotations.append(SimAnnotation(attack_truth["start_ns"], attack_truth["start_ns"], attack.ATTACK_LABEL,
                                         attack.describe(attack_truth)))
        annotations.sort(key=lambda a: a.start_ns)
    end_ns = start_ns + int(round(duration_s * 1e9))
    info = _dataset_info(sc, seed, start_ns, end_ns, outage_ns, motion, ideal)
    if attack_truth is not None:
        info["attack"] = attack_truth
    report("done", 1.0)
    return SimResult(scenario=sc, seed=seed, start_ns=start_ns, end_ns=end_ns, outage_start_ns=outage_ns,
                     streams=streams, imu_truth=imu_truth, annotations=annotations, info=info, motion=motion)


def truth_pose(motion: Motion, t: np.ndarray, draft_m: float) -> dict[str, np.ndarray]:
    """The /truth/pose columns at times t (s)."""
    k = motion.kinematics(t)
    v_n = k["v_n"]
    v_b = np.einsum("nji,nj->ni", k["C_nb"], v_n)
    speed = np.hypot(v_n[:, 0], v_n[:, 1])
    course = np.arctan2(v_n[:, 1], v_n[:, 0])
    slip = np.where(speed > 1e-3, np.mod(course - k["yaw"] + np.pi, 2 * np.pi) - np.pi, 0.0)
    c = motion.current(t)
    return {
        "lat_rad": k["lat"], "lon_rad": k["lon"], "height_m": k["h"], "q_nb_wxyz": k["q_nb_wxyz"],
        "roll_rad": k["roll"], "pitch_rad": k["pitch"], "yaw_rad": np.mod(k["yaw"], 2 * np.pi),
        "v_n": v_n, "v_b": v_b, "omega_nb_b": k["omega_nb_b"], "sideslip_rad": slip,
        "current_n": np.column_stack([c, np.zeros(len(t))]),
        "water_depth_m": motion.sea_depth(t) - draft_m,
        # beyond the contract
        "drift_rad": motion.drift(t), "speed_through_water_mps": motion.speed_through_water(t),
        "yaw_rate_route_rad_s": motion.yaw_rate_route(t), "omega_ib_b": k["omega_ib_b"], "f_ib_b": k["f_ib_b"],
    }


def _annotations(motion: Motion, start_ns: int, duration_s: float, outage_ns: int | None,
                 outage_s: float) -> list[SimAnnotation]:
    out = []
    if outage_ns is not None:
        out.append(SimAnnotation(outage_ns, outage_ns, _outage_label(),
                                 f"GNSS outage starts {outage_s:.0f} s into the trial (simulated)"))
    for tr in motion.turns:
        if tr.t0 >= duration_s:
            continue
        side = "starboard" if tr.angle > 0 else "port"
        text = f"turn {abs(np.rad2deg(tr.angle)):.0f} deg to {side} at up to {abs(np.rad2deg(tr.rate)):.1f} deg/s"
        out.append(SimAnnotation(start_ns + int(round(tr.t0 * 1e9)), start_ns + int(round(min(tr.t1, duration_s) * 1e9)),
                                 "turn", text))
    out.sort(key=lambda a: a.start_ns)
    return out


def _outage_label() -> str:
    from schemas.messages import OUTAGE_START_LABEL

    return OUTAGE_START_LABEL


def _mount(cfg: dict) -> dict:
    return {"lever_arm_m": [float(x) for x in cfg.get("lever_arm_m", [0.0, 0.0, 0.0])],
            "misalignment_deg": [float(x) for x in cfg.get("misalignment_deg", [0.0, 0.0, 0.0])]}


def _dataset_info(sc: Scenario, seed: int, start_ns: int, end_ns: int, outage_ns: int | None, motion: Motion,
                  ideal: bool) -> dict[str, Any]:
    d = sc.data
    sensors_info: dict[str, Any] = {}
    mounting: dict[str, Any] = {}
    for dev, topic in DEVICE_TOPICS.items():
        cfg = d[dev]
        if not cfg["enabled"]:
            continue
        sensors_info[dev] = {"model": cfg["model"], "rate_hz": float(cfg["rate_hz"]), "topic": topic}
        if dev == "depth":
            sensors_info[dev]["device"] = "dvl"
        elif dev == "dvl" and d["wire"]["dvl_protocol"] != "nmea":
            sensors_info[dev]["protocol"] = d["wire"]["dvl_protocol"]
        elif dev == "imu":
            mounting[dev] = {"lever_arm_m": [0.0, 0.0, 0.0], "misalignment_deg": [0.0, 0.0, 0.0]}
        else:
            mounting[dev] = _mount(cfg)
    lat, lon, h = motion.position(np.array([0.0]))
    info: dict[str, Any] = {
        "vessel": dict(d["vessel"]),
        "sensors": sensors_info,
        "mounting": mounting,
        "origin": {"lat_deg": float(np.rad2deg(lat[0])), "lon_deg": float(np.rad2deg(lon[0])), "height_m": float(h[0])},
        "scenario": sc.name,
        "scenario_source": sc.source,
        "seed": seed,
        "start_ns": start_ns,
        "end_ns": end_ns,
        "outage_start_ns": outage_ns,
        "ideal": bool(ideal),
        "overrides": dict(sc.overrides),
        "generator": "seatrial.sim",
        "reference_point": "imu",
    }
    if d["imu"]["enabled"]:
        info["imu_error_model"] = sensors.imu_model_si(d["imu"])
        # what the IMU's datasheet / Allan run states (Table 1), the part of the truth a user of the IMU has:
        # Method 2's error model where its configuration leaves the defaults
        # (an ideal trial's sensors have none: it states none, and a filter keeps its own)
        if not ideal:
            info["imu_noise"] = sensors.imu_noise_table(d["imu"])
    if d["dvl"]["enabled"]:
        info["dvl_error_model"] = {"noise_mps": d["dvl"]["noise_mps"], "scale_error": d["dvl"]["scale_error"],
                                   "max_bottom_range_m": d["dvl"]["max_bottom_range_m"]}
    return info


__all__ = ["CONTRACT_COLUMNS", "SimAnnotation", "SimError", "SimResult", "TOPIC_OF", "simulate"]
