"""A whole replay as a Rerun recording: ``write_rrd``.

Every series goes out in one ``send_columns`` call on the sensor-time timeline
(datetime64[ns]); styling (names, colours) is logged once, static; the
mounting frames are static transforms. The entity layout is :mod:`viz.layout`,
the embedded default view :mod:`viz.blueprint`.

Plots do not need more samples than a screen has pixels: series faster than
``max_rate_hz`` (default 10 Hz) are sent every k-th sample (k fixed per series,
first sample kept); the map gets 1 Hz, the 3D attitude ``max_rate_hz``. Boolean
flags (e.g. DVL rejections) are never thinned: each True epoch is a marker.
``max_rate_hz=None`` keeps every sample.

Long trials: a series that would still send more than :data:`POINT_BUDGET`
rows at that rate (a 10 Hz series of more than 2.8 hours) is sent instead as
its min/max envelope over :data:`ENVELOPE_BINS` equal-time bins of *every*
sample (:func:`viz.decimate.envelope`): the bin means as the series, each
column's bin minimum and maximum as two fainter, thinner lines (points for a
point series) on the same plot, so a spike of one sample stays visible; a
24-hour series keeps a point every 4.3 s. The 3D attitude is thinned to at
most POINT_BUDGET poses. Series under the budget (any trial of an hour or
two) are sent as before, sample for sample. A recording's rows are thus
bounded by the number of series, not by the trial's length; its size is
returned by :func:`write_rrd` (``replay --rrd`` prints it).
"""

from __future__ import annotations

import os
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nav.mounting import MountingError, device_mounting
from nav.spill import release_mapped, trim_heap
from viz import layout as L
from viz.errors import NothingToDrawError, VizError

DEFAULT_MAX_RATE_HZ = 10.0
MAP_RATE_HZ = 1.0
#: a series sending more rows than this (after the rate ceiling) is sent as its min/max envelope
POINT_BUDGET = 100_000
#: bins of such an envelope (each bin: mean, min, max of every sample in it)
ENVELOPE_BINS = 20_000
#: alpha of an envelope's min and max lines
ENVELOPE_ALPHA = 110


@dataclass
class _Plan:
    """What will be logged: entity paths first (the blueprint needs them), then the sends."""

    steps: list[Callable[[Any], None]] = field(default_factory=list)
    paths: list[str] = field(default_factory=list)
    method_groups: dict[str, list] = field(default_factory=dict)
    rows: dict[str, int] = field(default_factory=dict)
    #: path -> (min, max) of the plotted values, for the plots' default y range
    ranges: dict[str, tuple[float, float]] = field(default_factory=dict)
    map_zoom: float | None = None
    outage_ns: int | None = None

    def extent(self, path: str, values: np.ndarray) -> None:
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size:
            self.ranges[path] = (float(v.min()), float(v.max()))

    def add(self, path: str, step: Callable[[Any], None], rows: int = 1) -> None:
        if path not in self.paths:
            self.paths.append(path)
        self.rows[path] = self.rows.get(path, 0) + rows
        self.steps.append(step)
        # every 16 entities, what planning them read of the replay's arrays on disk (a streamed replay's streams
        # and series, nav.spill) let go, and the C heap the envelopes' temporaries freed (nav.spill.trim_heap):
        # the plan keeps the thinned rows it sends, the pages of a day's 100 Hz series add up (1.4 GB at 24 h;
        # after every entity the page walks cost 40 s of CPU)
        if len(self.steps) % 16 == 0:
            release_mapped()
            trim_heap()


def stride_for(t_ns: np.ndarray, max_rate_hz: float | None) -> int:
    """Every how many samples to send so that a series stays at or below max_rate_hz."""
    if max_rate_hz is None or t_ns.shape[0] < 3:
        return 1
    dt = np.median(np.diff(t_ns[: min(t_ns.shape[0], 10_000)])) / 1e9
    if not np.isfinite(dt) or dt <= 0:
        return 1
    return max(1, int(np.floor((1.0 / max_rate_hz) / dt + 1e-6)))


def _time(t_ns: np.ndarray):
    import rerun as rr

    return [rr.TimeColumn(L.TIMELINE, timestamp=L.ns_to_datetime64(t_ns))]


def _lines(plan: _Plan, path: str, t_ns, values, names, colors, widths=None, max_rate_hz=None) -> None:
    """A line plot entity: (N,) or (N, K) values, one named line per column."""
    import rerun as rr

    t_ns = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(values, dtype=np.float64)
    if t_ns.shape[0] == 0:
        return
    names = [names] if isinstance(names, str) else list(names)
    colors = [colors] if isinstance(colors[0], int) else list(colors)
    widths = list(widths) if widths is not None else [1.5] * len(names)
    k = stride_for(t_ns, max_rate_hz)
    if max_rate_hz is not None and _over_budget(t_ns.shape[0], k):
        t_ns, v, names, colors, widths = _envelope_columns(t_ns, v, names, colors, widths)
    else:
        t_ns, v = t_ns[::k], v[::k]
    style = rr.SeriesLines(names=names, colors=colors, widths=widths)

    def step(rec, path=path, t_ns=t_ns, v=v, style=style):
        rec.log(path, style, static=True)
        rec.send_columns(path, indexes=_time(t_ns), columns=rr.Scalars.columns(scalars=v))

    plan.extent(path, v)
    plan.add(path, step, t_ns.shape[0])


def _points(plan: _Plan, path: str, t_ns, values, name: str, color, marker: str = "Cross", size: float = 5.0) -> None:
    import rerun as rr

    t_ns = np.asarray(t_ns, dtype=np.int64)
    if t_ns.shape[0] == 0:
        return
    v = np.asarray(values, dtype=np.float64)
    if _over_budget(t_ns.shape[0], 1):
        t_ns, v, names, colors, _ = _envelope_columns(t_ns, v, [name], [color], [size])
        style = rr.SeriesPoints(names=names, colors=colors, markers=[marker] * 3,
                                marker_sizes=[size, size * 0.6, size * 0.6])
    else:
        style = rr.SeriesPoints(names=[name], colors=[color], markers=[marker], marker_sizes=[size])

    def step(rec, path=path, t_ns=t_ns, v=v, style=style):
        rec.log(path, style, static=True)
        rec.send_columns(path, indexes=_time(t_ns), columns=rr.Scalars.columns(scalars=v))

    plan.extent(path, v)
    plan.add(path, step, t_ns.shape[0])


def _over_budget(n: int, k: int) -> bool:
    """True when ``n`` samples sent every ``k``-th would exceed :data:`POINT_BUDGET` rows."""
    return -(-n // k) > POINT_BUDGET


def _faint(c) -> tuple[int, int, int, int]:
    return (*(int(x) for x in tuple(c)[:3]), ENVELOPE_ALPHA)


def _envelope_columns(t_ns, v, names, colors, widths):
    """A long series as the bin means, then every column's bin minima, then its maxima (viz.decimate.envelope over
    every sample): (bin centre times int64 ns, (B, 3K) values, names, colours, widths of the 3K lines)."""
    from viz.decimate import envelope

    env = envelope(t_ns, v, ENVELOPE_BINS)
    cols = [np.reshape(a, (a.shape[0], -1)) for a in (env.mean, env.lo, env.hi)]
    faint = [_faint(c) for c in colors]
    thin = [max(0.5, 0.5 * w) for w in widths]
    return (np.round(env.t).astype(np.int64), np.hstack(cols), list(names) + [f"{n} min" for n in names]
            + [f"{n} max" for n in names], list(colors) + faint + faint, list(widths) + thin + thin)


def _static(plan: _Plan, path: str, *archetypes) -> None:
    def step(rec, path=path, archetypes=archetypes):
        for a in archetypes:
            rec.log(path, a, static=True)

    plan.add(path, step, 1)


# --------------------------------------------------------------------------- map


def _deg_latlon(lat_rad, lon_rad) -> np.ndarray:
    return np.column_stack([np.rad2deg(lat_rad), np.rad2deg(lon_rad)])


def _track(plan: _Plan, base: str, t_ns, lat_rad, lon_rad, color, label: str, width: float = 2.0,
           position: bool = True) -> None:
    """A static GeoLineString of a track (1 Hz) and a GeoPoint moving along it in time."""
    import rerun as rr

    t_ns = np.asarray(t_ns, dtype=np.int64)
    ok = np.isfinite(lat_rad) & np.isfinite(lon_rad)
    t_ns, lat_rad, lon_rad = t_ns[ok], np.asarray(lat_rad)[ok], np.asarray(lon_rad)[ok]
    if t_ns.shape[0] < 2:
        return
    k = stride_for(t_ns, MAP_RATE_HZ)
    idx = np.r_[np.arange(0, t_ns.shape[0], k), t_ns.shape[0] - 1] if (t_ns.shape[0] - 1) % k else np.arange(0, t_ns.shape[0], k)
    ll = _deg_latlon(lat_rad[idx], lon_rad[idx])
    _static(plan, f"{base}/track", rr.GeoLineStrings(lat_lon=[ll], radii=rr.Radius.ui_points(width), colors=[color]))
    if position:
        tt = t_ns[idx]

        def step(rec, path=f"{base}/position", tt=tt, ll=ll):
            rec.log(path, rr.GeoPoints.from_fields(radii=rr.Radius.ui_points(6.0), colors=[color]), static=True)
            rec.send_columns(path, indexes=_time(tt), columns=rr.GeoPoints.columns(positions=ll))

        plan.add(f"{base}/position", step, tt.shape[0])


def _reference(trial) -> tuple[str, Any]:
    """The reference stream for the map and attitude: truth if simulated, else RTK GNSS."""
    truth = trial.streams.get("truth")
    if truth is not None and len(truth):
        return "truth", truth
    return "gnss", trial.streams.get("gnss_fix")


def _plan_map(plan: _Plan, trial, traces, outage_ns: int | None) -> None:
    import rerun as rr

    ref_kind, ref = _reference(trial)
    if ref is not None and len(ref):
        _track(plan, f"{L.MAP}/reference", ref.t_ns, ref["lat_rad"], ref["lon_rad"], L.REFERENCE_COLOR,
               f"reference ({ref_kind})", width=3.0)
    fix = trial.streams.get("gnss_fix")
    if fix is not None and len(fix):
        leg = fix if outage_ns is None else fix.between(None, outage_ns)
        if len(leg) >= 2:
            k = stride_for(leg.t_ns, MAP_RATE_HZ)
            ll = _deg_latlon(leg["lat_rad"][::k], leg["lon_rad"][::k])
            _static(plan, f"{L.MAP}/gnss_leg",
                    rr.GeoLineStrings(lat_lon=[ll], radii=rr.Radius.ui_points(4.0), colors=[L.GNSS_COLOR]))
    if outage_ns is not None:
        src = ref if ref is not None and len(ref) else None
        if src is not None:
            i = int(np.clip(np.searchsorted(src.t_ns, outage_ns), 0, len(src) - 1))
            _static(plan, f"{L.MAP}/outage_start",
                    rr.GeoPoints(lat_lon=_deg_latlon(src["lat_rad"][i:i + 1], src["lon_rad"][i:i + 1]),
                                 radii=rr.Radius.ui_points(10.0), colors=[L.OUTAGE_COLOR]))
    names = list(traces)
    for name, tr in traces.items():
        if "solution/lat_rad" in tr and "solution/lon_rad" in tr:
            lat, lon = tr["solution/lat_rad"], tr["solution/lon_rad"]
            _track(plan, f"{L.MAP}/{name}", lat.t_ns, lat.values, lon.values, L.method_color(names, name),
                   L.method_title(name))
        if "baseline/lat_rad" in tr and "baseline/lon_rad" in tr:  # the method's plain baseline (nav.trace), dim
            lat, lon = tr["baseline/lat_rad"], tr["baseline/lon_rad"]
            _track(plan, f"{L.MAP}/{name}/baseline", lat.t_ns, lat.values, lon.values,
                   _dim(L.method_color(names, name)), f"{L.method_title(name)} baseline", width=1.0, position=False)


# --------------------------------------------------------------------------- 3D


def _attitude_source(trial, traces) -> tuple[np.ndarray, np.ndarray] | None:
    """(t_ns, q_nb_wxyz): truth; else gyrocompass heading with FOG roll and pitch; else a method's solution."""
    truth = trial.streams.get("truth")
    if truth is not None and len(truth) and "q_nb_wxyz" in truth:
        return truth.t_ns, truth["q_nb_wxyz"]
    hdg = trial.streams.get("heading")
    att = trial.streams.get("attitude_ref")
    if hdg is not None and len(hdg):
        t = hdg.t_ns
        if att is not None and len(att):
            ta = (att.t_ns - t[0]).astype(np.float64)
            tq = (t - t[0]).astype(np.float64)
            roll, pitch = np.interp(tq, ta, att["roll_rad"]), np.interp(tq, ta, att["pitch_rad"])
        else:
            roll = pitch = np.zeros(t.shape[0])
        return t, L.euler_to_q_nb_wxyz(roll, pitch, hdg["heading_rad"])
    for tr in traces.values():
        if all(f"solution/{a}_rad" in tr for a in ("roll", "pitch", "heading")):
            h = tr["solution/heading_rad"]
            return h.t_ns, L.euler_to_q_nb_wxyz(tr["solution/roll_rad"].values, tr["solution/pitch_rad"].values,
                                                 h.values)
    return None


def _plan_world(plan: _Plan, trial, traces, max_rate_hz) -> None:
    import rerun as rr

    source = _attitude_source(trial, traces)
    mounting = trial.mounting
    if source is None and not mounting:
        return
    length = float((trial.info.get("vessel") or {}).get("length_m", 50.0)) if isinstance(trial.info.get("vessel"), dict) else 50.0
    _static(plan, L.WORLD, rr.ViewCoordinates.FRD)  # n frame: x north, y east, z down
    _static(plan, f"{L.VESSEL}/hull",
            rr.Boxes3D(half_sizes=[[length / 2, length * 0.09, length * 0.04]], centers=[[0.0, 0.0, -length * 0.02]],
                       colors=[(90, 110, 140, 120)], fill_mode="solid", labels=["hull"], show_labels=False))
    axis = length * 0.35
    _static(plan, f"{L.VESSEL}/axes",
            rr.Arrows3D(vectors=[[axis, 0, 0], [0, axis * 0.5, 0], [0, 0, axis * 0.5]],
                        colors=[(255, 70, 70), (70, 220, 70), (80, 130, 255)],
                        labels=["bow", "", ""], show_labels=True, radii=[length * 0.006]))
    if source is not None:
        t_ns, q = source
        k = stride_for(t_ns, max_rate_hz)
        if max_rate_hz is not None and _over_budget(t_ns.shape[0], k):  # a long trial: at most POINT_BUDGET poses
            k = -(-t_ns.shape[0] // POINT_BUDGET)
        t_ns, q_xyzw = t_ns[::k], L.q_wxyz_to_xyzw(q[::k])

        def step(rec, t_ns=t_ns, q_xyzw=q_xyzw):
            rec.send_columns(L.VESSEL, indexes=_time(t_ns), columns=rr.Transform3D.columns(quaternion=q_xyzw))

        plan.add(L.VESSEL, step, t_ns.shape[0])
    for device, mount in sorted(mounting.items()):
        try:
            m = device_mounting(mounting, device)
        except MountingError:
            continue  # a mounting nav cannot read is not drawn (replay says what is wrong with it)
        path = f"{L.VESSEL}/{L.entity_part(device)}"
        _static(plan, path, rr.Transform3D(translation=m.lever_arm_b.tolist(), mat3x3=m.C_b_device),
                rr.TransformAxes3D(axis_length=length * 0.08),
                rr.Points3D(positions=[[0.0, 0.0, 0.0]], radii=[length * 0.01], colors=[L.SENSOR_COLOR],
                            labels=[device], show_labels=True))


# --------------------------------------------------------------------------- time series

def _error_part(name: str) -> str:
    """``error/horizontal_m`` -> ``horizontal``; ``error/dvl_speed_mps`` -> ``speed`` (DVL alone)."""
    rest = name.split("/", 1)[1]
    base = L.strip_unit_suffix(rest)
    return "speed" if base == "dvl_speed" else L.entity_part(base)


def _plan_standard(plan: _Plan, trial, traces, max_rate_hz) -> None:
    names = list(traces)
    colors = {n: L.method_color(names, n) for n in names}
    dvl_alone_done = False
    for n, tr in traces.items():
        for key, s in tr.series.items():
            if not key.startswith("error/") or s.values.ndim != 1 or s.t_ns.shape[0] == 0:
                continue
            unit, scale = L.series_unit(s.unit, key.split("/", 1)[1])
            v = np.asarray(s.values, dtype=np.float64) * scale
            part = _error_part(key)
            if L.strip_unit_suffix(key.split("/", 1)[1]) == "dvl_speed":
                if dvl_alone_done:
                    continue  # the same DVL against the same reference for every method
                dvl_alone_done = True
                _lines(plan, f"{L.ERRORS}/speed/dvl_alone", s.t_ns, v, "DVL alone", L.DVL_COLOR, widths=[1.0],
                       max_rate_hz=max_rate_hz)
                continue
            _lines(plan, f"{L.ERRORS}/{part}/{n}", s.t_ns, v, L.method_title(n), colors[n], max_rate_hz=max_rate_hz)

    # heading against the gyrocompass, roll and pitch against the FOG
    hdg, att, truth = (trial.streams.get(s) for s in ("heading", "attitude_ref", "truth"))
    deg = 180.0 / np.pi
    if hdg is not None and len(hdg):
        _lines(plan, f"{L.ATTITUDE}/heading/gyrocompass", hdg.t_ns, np.mod(hdg["heading_rad"], 2 * np.pi) * deg,
               "gyrocompass", L.SENSOR_COLOR, max_rate_hz=max_rate_hz)
    if att is not None and len(att):
        for a in ("roll", "pitch"):
            _lines(plan, f"{L.ATTITUDE}/{a}/fog", att.t_ns, att[f"{a}_rad"] * deg, "FOG", L.SENSOR_COLOR,
                   max_rate_hz=max_rate_hz)
    if truth is not None and len(truth):
        if "yaw_rad" in truth:
            _lines(plan, f"{L.ATTITUDE}/heading/reference", truth.t_ns, np.mod(truth["yaw_rad"], 2 * np.pi) * deg,
                   "truth", L.REFERENCE_LINE_COLOR, widths=[1.0], max_rate_hz=max_rate_hz)
        for a in ("roll", "pitch"):
            if f"{a}_rad" in truth:
                _lines(plan, f"{L.ATTITUDE}/{a}/reference", truth.t_ns, truth[f"{a}_rad"] * deg, "truth",
                       L.REFERENCE_LINE_COLOR, widths=[1.0], max_rate_hz=max_rate_hz)
    for n, tr in traces.items():
        for a, key in (("heading", "solution/heading_rad"), ("roll", "solution/roll_rad"),
                       ("pitch", "solution/pitch_rad")):
            if key in tr:
                v = tr[key].values * deg
                _lines(plan, f"{L.ATTITUDE}/{a}/{n}", tr[key].t_ns, np.mod(v, 360.0) if a == "heading" else v,
                       L.method_title(n), colors[n], max_rate_hz=max_rate_hz)

    # speeds: GNSS, DVL raw, the methods (speed KF, INS), truth
    vel, dvl = trial.streams.get("gnss_vel"), trial.streams.get("dvl")
    if vel is not None and len(vel):
        _lines(plan, f"{L.SPEED}/gnss", vel.t_ns, vel["speed_mps"], "GNSS", L.GNSS_COLOR, max_rate_hz=max_rate_hz)
    if dvl is not None and len(dvl):
        lock = dvl["bottom_lock"].astype(bool) if "bottom_lock" in dvl else np.ones(len(dvl), bool)
        v = dvl["v_d"][lock]
        _points(plan, f"{L.SPEED}/dvl_raw", dvl.t_ns[lock], np.hypot(v[:, 0], v[:, 1]), "DVL raw (bottom track)",
                L.DVL_COLOR, marker="Circle", size=1.5)
    if truth is not None and len(truth) and "v_n" in truth:
        _lines(plan, f"{L.SPEED}/reference", truth.t_ns, np.hypot(truth["v_n"][:, 0], truth["v_n"][:, 1]), "truth",
               L.REFERENCE_LINE_COLOR, widths=[1.0], max_rate_hz=max_rate_hz)
    for n, tr in traces.items():
        if "solution/speed_mps" in tr:
            label = "speed KF" if n.startswith("method1") else "INS"
            _lines(plan, f"{L.SPEED}/{n}", tr["solution/speed_mps"].t_ns, tr["solution/speed_mps"].values,
                   f"{L.method_title(n)} ({label})", colors[n], max_rate_hz=max_rate_hz)


def _dim(c) -> tuple[int, int, int]:
    return tuple(int(x * 0.55) for x in c)  # type: ignore[return-value]


def _sparse(t_ns: np.ndarray) -> bool:
    """Epochs seconds apart (e.g. one per DZUPT window): drawn with a marker at each."""
    return t_ns.shape[0] < 2000 and (t_ns.shape[0] < 2 or np.median(np.diff(t_ns)) >= 5e9)


def sd_bands(series: dict) -> dict[str, tuple[np.ndarray, str]]:
    """{estimate name: (its sd, with the estimate's values' shape; the sd series' name)} from the ``sd`` roles.

    An ``sd`` series names what it is of (``of``): one series of the same
    shape, or (a K-column table) one 1-D series per column; times must match.
    """
    out: dict[str, tuple[np.ndarray, str]] = {}
    for sd_name, sd in series.items():
        if sd.role != "sd" or sd.of is None:
            continue
        targets = [sd.of] if isinstance(sd.of, str) else list(sd.of)
        cols = [None] if isinstance(sd.of, str) else list(range(len(targets)))
        for target, j in zip(targets, cols):
            s = series.get(target)
            if s is None or not np.array_equal(s.t_ns, sd.t_ns):
                continue
            v = np.asarray(sd.values if j is None else sd.values[:, j], dtype=np.float64)
            if v.size == np.asarray(s.values).size:
                out[target] = (v.reshape(np.asarray(s.values).shape), sd_name)
    return out


#: K-column series wider than this are split by label prefix (``phi_n``, ``dv_e`` ...) into plots of their own
SPLIT_COLUMNS = 6


class _MethodPlots:
    """The plots of one method's tab: {group: {view key: [entity paths]}}, in the order drawn."""

    def __init__(self, method: str, color):
        self.method, self.color = method, color
        self.views: dict[str, dict[str, list[str]]] = {}
        self.where: dict[str, tuple[str, str]] = {}     # series name -> (group, view key) of its main plot
        self.attached: list[tuple[str, str, str, bool]] = []  # (of, path, attached series' group, an update)
        self._colors: dict[tuple[str, str], int] = {}

    def view(self, group: str, key: str, path: str, name: str | None = None) -> None:
        paths = self.views.setdefault(group, {}).setdefault(key, [])
        if path not in paths:
            paths.append(path)
        if name is not None:
            self.where.setdefault(name, (group, key))

    def color_in(self, group: str, key: str):
        """The method's colour for the first line of a plot, distinct colours for the next."""
        i = self._colors.get((group, key), 0)
        self._colors[(group, key)] = i + 1
        if i == 0:
            return self.color
        c = L.palette(i - 1)
        return c if c != self.color else L.palette(i + 3)

    def attach(self, of: str, path: str, group: str, update: bool = False) -> None:
        """Draw ``path`` on the plot of series ``of`` too; an ``update`` of it (e.g. DZUPT's) is named in the title."""
        self.attached.append((of, path, group, update))

    def result(self) -> list[tuple[str, list[tuple[str, list[str]]]]]:
        titles_extra: dict[tuple[str, str], list[str]] = {}
        for of, path, group, update in self.attached:
            if of not in self.where:
                continue
            g, key = self.where[of]
            self.view(g, key, path)
            if update and group != g:
                titles_extra.setdefault((g, key), []).append(group)
        out = []
        for group, views in self.views.items():
            plots = []
            for key, paths in views.items():
                unit, _, tail = key.partition("|")
                panel, _, prefix = tail.partition("|")
                title = group.replace("_", " ")
                if panel and panel != group:
                    title += f" {L.strip_unit_suffix(panel).replace('_', ' ')}"
                if prefix:
                    title += f": {prefix}"
                if unit:
                    title += f" ({unit})"
                others = titles_extra.get((group, key))
                if others:
                    title += " with each " + " and ".join(f"{L.group_title(o)} update" for o in dict.fromkeys(others))
                plots.append((title, paths))
            out.append((group, plots))
        return out


def _plan_method(plan: _Plan, method: str, trace, color, max_rate_hz) -> list[tuple[str, list[tuple[str, list[str]]]]]:
    """Every non-standard series of a trace under /<method>/<group>/..., each drawn by its role (nav.trace).

    Returns the plots for the method's tab: [(group, [(plot title, [entity paths])])], one plot per
    group, unit and ``panel`` shown (so deg/s and m/s^2 do not share an axis).
    """
    series = trace.series
    bands = sd_bands(series)
    consumed = {sd_name for _, sd_name in bands.values()}
    plots = _MethodPlots(method, color)
    for group, names in trace.groups():
        if group in ("error", "solution") and all(n in L.STANDARD_SERIES or n.startswith("error/") for n in names):
            continue
        gpart = L.entity_part(group)
        for name in names:
            s = series[name]
            if (name in L.STANDARD_SERIES or name.startswith("error/") or s.role == "error" or name in consumed
                    or s.t_ns.shape[0] == 0):
                continue
            if s.unit.strip() == "ns" or not (np.issubdtype(s.values.dtype, np.number) or s.values.dtype == np.bool_):
                continue  # times (e.g. window starts) and non-numbers are not plotted
            rest = name.split("/", 1)[1] if "/" in name else name
            path = f"/{method}/{gpart}/" + "/".join(L.entity_part(p) for p in rest.split("/"))
            if s.role == "marker":
                _plan_marker(plan, plots, group, name, path, rest, s, series)
            elif s.role == "statistic":
                _plan_statistic(plan, plots, group, name, path, rest, s)
            elif s.values.ndim == 1:
                _plan_line(plan, plots, group, name, path, rest, s, bands.get(name), max_rate_hz)
            else:
                _plan_columns(plan, plots, group, name, path, rest, s, bands.get(name), max_rate_hz)
    return plots.result()


def _key(unit: str, s) -> str:
    return f"{unit}|{s.panel}" if s.panel else unit


def _plan_marker(plan, plots, group, name, path, rest, s, series) -> None:
    """Points: at the values of a float marker (the NIS of each rejected epoch), or of its ``of`` for flags."""
    target = series.get(s.of) if s.of else None
    if s.values.dtype == np.bool_:
        flag = s.values if s.values.ndim == 1 else s.values.any(axis=1)
        on = np.flatnonzero(flag)
        t, y, unit = s.t_ns[on], np.ones(on.size), ""
        if target is not None and target.values.ndim == 1 and target.t_ns.shape[0]:
            unit, scale = L.series_unit(target.unit, s.of.split("/", 1)[-1])
            y = np.interp(t.astype(np.float64), target.t_ns.astype(np.float64),
                          np.asarray(target.values, np.float64)) * scale
    else:
        unit, scale = L.series_unit(s.unit, rest)
        v = np.asarray(s.values, dtype=np.float64).reshape(s.t_ns.shape[0], -1)
        t, y = s.t_ns, v[:, 0] * scale
    _points(plan, path, t, y, L.series_label(rest, ""), L.REJECTED_COLOR, marker="Cross", size=6.0)
    if target is not None:
        plots.attach(s.of, path, group)
    else:
        plots.view(group, _key(unit, s), path, name)


def _plan_statistic(plan, plots, group, name, path, rest, s) -> None:
    """Points at each epoch, with the consistency bounds as lines."""
    unit, scale = L.series_unit(s.unit, rest)
    v = np.asarray(s.values, dtype=np.float64).reshape(s.t_ns.shape[0], -1)[:, 0] * scale
    _points(plan, path, s.t_ns, v, L.series_label(rest, unit), plots.color_in(group, _key(unit, s)),
            marker="Circle", size=2.0)
    plots.view(group, _key(unit, s), path, name)
    if s.bounds is not None:
        t = s.t_ns[[0, -1]]
        lo, hi = (b * scale for b in s.bounds)
        _lines(plan, path + "/bounds", t, np.array([[lo, hi], [lo, hi]]),
               [f"{L.strip_unit_suffix(rest)} lower bound", f"{L.strip_unit_suffix(rest)} upper bound"],
               [L.REFERENCE_LINE_COLOR, L.REFERENCE_LINE_COLOR], widths=[1.0, 1.0])
        plots.view(group, _key(unit, s), path + "/bounds")


def _plan_line(plan, plots, group, name, path, rest, s, band, max_rate_hz) -> None:
    """An estimate (or a truth, or an sd without its estimate): a line, with its +/-3 sd band."""
    b = L.SD_BOUND
    unit, scale = L.series_unit(s.unit, rest)
    v = np.asarray(s.values, dtype=np.float64) * scale
    label = L.series_label(rest, unit) + (" (reference)" if s.role == "truth" else "")
    key = _key(unit, s)
    c = L.REFERENCE_LINE_COLOR if s.role == "truth" else plots.color_in(group, key)
    if band is None:
        _lines(plan, path, s.t_ns, v, label, c, widths=[1.0] if s.role == "truth" else None, max_rate_hz=max_rate_hz)
    else:
        sd = band[0] * scale
        _lines(plan, path, s.t_ns, np.column_stack([v, v + b * sd, v - b * sd]),
               [label, f"+{b:g} sd", f"-{b:g} sd"], [c, _dim(c), _dim(c)],
               widths=[1.5, 1.0, 1.0], max_rate_hz=max_rate_hz)
    sparse = _sparse(s.t_ns)
    if sparse:
        _points(plan, path + "/epochs", s.t_ns, v, f"{L.series_label(rest, '')} (each epoch)", c,
                marker="Circle", size=3.0)
    if s.of is not None and s.role in ("truth", "estimate"):
        plots.attach(s.of, path + "/epochs" if sparse else path, group, update=s.role == "estimate")
        if s.role == "truth":
            return
    plots.view(group, key, path, name)


#: the rows of a table read a piece at a time (:func:`_table_columns`)
TABLE_PIECE_ROWS = 1 << 16


def _table_columns(values, cols: list[int], scale: np.ndarray) -> np.ndarray:
    """Columns ``cols`` of a (N, K...) table as float64, each times its ``scale`` (one value a column of the
    table), read a piece of rows at a time and the pages read of a table on disk let go after each: the same
    values as the whole table scaled, without it in memory (a day of Method 2's 21-column covariance
    diagonal at 10 Hz is 145 MB, of which a group of three columns is 21 MB)."""
    a = np.asarray(values).reshape(values.shape[0], -1)
    out = np.empty((a.shape[0], len(cols)))
    for i in range(0, a.shape[0], TABLE_PIECE_ROWS):
        out[i:i + TABLE_PIECE_ROWS] = np.asarray(a[i:i + TABLE_PIECE_ROWS][:, cols], dtype=np.float64) * scale[cols]
        release_mapped()
    return out


def _plan_columns(plan, plots, group, name, path, rest, s, band, max_rate_hz) -> None:
    """A K-column series: one entity per unit (and label prefix when wide), or per column with its sd band."""
    b = L.SD_BOUND
    width = int(np.prod(s.values.shape[1:], dtype=np.int64))
    labels = list(s.labels) if s.labels else [f"{j}" for j in range(width)]
    units = [L.series_unit(s.unit, rest) if s.unit.strip() else L.series_unit("", lab) for lab in labels]
    if not s.unit.strip() and all(u[0] == "" for u in units):
        units = [L.series_unit("", rest)] * len(labels)
    scale = np.array([u[1] for u in units], dtype=np.float64)
    truth = s.role == "truth"
    if band is not None:
        for j, lab in enumerate(labels):
            cj = L.palette(j)
            sub = f"{path}/{L.entity_part(lab)}"
            vj = _table_columns(s.values, [j], scale)[:, 0]
            sdj = _table_columns(band[0], [j], scale)[:, 0]
            _lines(plan, sub, s.t_ns, np.column_stack([vj, vj + b * sdj, vj - b * sdj]),
                   [L.series_label(f"{L.strip_unit_suffix(rest)} {lab}", units[j][0]),
                    f"{L.strip_unit_suffix(lab)} +{b:g} sd", f"{L.strip_unit_suffix(lab)} -{b:g} sd"],
                   [cj, _dim(cj), _dim(cj)], widths=[1.5, 1.0, 1.0], max_rate_hz=max_rate_hz)
            plots.view(group, _key(units[j][0], s), sub, name)
        return
    # one entity per unit shown (and per label prefix when the series is wide, e.g. a covariance diagonal)
    keys: dict[str, list[int]] = {}
    for j, lab in enumerate(labels):
        key = _key(units[j][0], s)
        if width > SPLIT_COLUMNS and "_" in lab:
            key = f"{units[j][0]}|{s.panel or ''}|{lab.split('_', 1)[0]}"
        keys.setdefault(key, []).append(j)
    for key, cols in keys.items():
        unit, _, tail = key.partition("|")
        prefix = tail.partition("|")[2]
        name_part = prefix or (labels[cols[0]] if len(cols) == 1 else unit) or "value"
        sub = path if len(keys) == 1 else f"{path}/{L.entity_part(name_part)}"
        vkey = f"{unit}|{s.panel or rest}|{prefix}" if prefix else key
        # a column's name says which series it is of: "innovation direction (deg)", not "direction (deg)"
        base = L.strip_unit_suffix(rest).replace("_", " ")
        colors = [L.REFERENCE_LINE_COLOR if truth else plots.color_in(group, vkey) for _ in cols]
        _lines(plan, sub, s.t_ns, _table_columns(s.values, cols, scale),
               [L.series_label(f"{base} {L.strip_unit_suffix(labels[j])}", units[j][0]) + (" (reference)" if truth else "")
                for j in cols],
               colors, widths=[1.0] * len(cols) if truth else None, max_rate_hz=max_rate_hz)
        if truth and s.of is not None:
            plots.attach(s.of, sub, group)
        else:
            plots.view(group, vkey, sub, name)


# --------------------------------------------------------------------------- events, summary


def _plan_events(plan: _Plan, trial, traces, outage_ns: int | None) -> None:
    import rerun as rr

    trial_events: list[tuple[int, str, str]] = []
    if outage_ns is not None:
        trial_events.append((int(outage_ns), "WARN", "outage-start: GNSS cut off here; the reference takes over"))
    for a in trial.annotations:
        if outage_ns is not None and a.start_ns == outage_ns and "outage" in a.label:
            continue
        trial_events.append((int(a.start_ns), "INFO", f"{a.label}: {a.text}"))
    kinds = {e.kind for tr in traces.values() for e in tr.events}
    dvl = trial.streams.get("dvl")
    if "bottom-lock-lost" not in kinds and dvl is not None and len(dvl) and "bottom_lock" in dvl:
        lock = dvl["bottom_lock"].astype(np.int8)
        change = np.flatnonzero(np.diff(lock)) + 1
        for i in change:
            if lock[i]:
                trial_events.append((int(dvl.t_ns[i]), "INFO", "bottom-lock-regained: DVL bottom track back"))
            else:
                trial_events.append((int(dvl.t_ns[i]), "WARN", "bottom-lock-lost: DVL lost bottom track"))
    streams = [("trial", trial_events)]
    for n, tr in traces.items():
        streams.append((n, [(e.t_ns, L.text_level(e.level), f"{e.kind}: {e.text}") for e in tr.events]))
    for name, events in streams:
        if not events:
            continue
        events.sort(key=lambda e: e[0])
        t = np.array([e[0] for e in events], dtype=np.int64)
        levels = [e[1] for e in events]
        texts = [e[2] for e in events]

        def step(rec, path=f"{L.EVENTS}/{L.entity_part(name)}", t=t, levels=levels, texts=texts):
            rec.send_columns(path, indexes=_time(t), columns=rr.TextLog.columns(text=texts, level=levels))

        plan.add(f"{L.EVENTS}/{L.entity_part(name)}", step, t.shape[0])


def _plan_summary(plan: _Plan, summary: dict) -> None:
    import rerun as rr

    from viz.tables import results_markdown

    if summary and summary.get("methods"):
        _static(plan, L.SUMMARY, rr.TextDocument(results_markdown(summary), media_type=rr.MediaType.MARKDOWN))


def _plan_card(plan: _Plan, card: dict) -> None:
    import rerun as rr

    from viz.tables import card_markdown

    text = card_markdown(card)
    if text:
        _static(plan, L.CARD, rr.TextDocument("## The trial (dataset card)\n\n" + text, media_type=rr.MediaType.MARKDOWN))


# --------------------------------------------------------------------------- entry points


def plan_recording(trial, traces, summary, *, outage_start_ns: int | None = None,
                   max_rate_hz: float | None = DEFAULT_MAX_RATE_HZ) -> _Plan:
    """Everything a recording of this run holds, in the order it is sent (nothing sent yet)."""
    if max_rate_hz is not None and not (max_rate_hz > 0):
        raise ValueError(f"max_rate_hz must be positive or None, got {max_rate_hz}")
    traces = dict(sorted((traces or {}).items(), key=lambda kv: L.method_sort_key(kv[0])))
    outage = outage_start_ns
    if outage is None:
        outage = (summary or {}).get("outage_start_ns")
    if outage is None:
        outage = trial.outage_start_ns
    plan = _Plan()
    _plan_summary(plan, summary or {})
    _plan_card(plan, getattr(trial, "card", {}))
    _plan_map(plan, trial, traces, outage)
    _plan_world(plan, trial, traces, max_rate_hz)
    _plan_standard(plan, trial, traces, max_rate_hz)
    names = list(traces)
    for n, tr in traces.items():
        plan.method_groups[n] = _plan_method(plan, n, tr, L.method_color(names, n), max_rate_hz)
    _plan_events(plan, trial, traces, outage)
    if not plan.steps:
        raise NothingToDrawError("nothing to draw: the trial has no navigation streams and no traces")
    plan.outage_ns = outage
    plan.map_zoom = _map_zoom(trial, traces)
    return plan


def _map_zoom(trial, traces, view_px: float = 520.0) -> float | None:
    """A web-map zoom level at which every track fits a map view about view_px wide."""
    lats, lons = [], []
    _, ref = _reference(trial)
    if ref is not None and len(ref):
        lats.append(np.asarray(ref["lat_rad"])), lons.append(np.asarray(ref["lon_rad"]))
    for tr in traces.values():
        if "solution/lat_rad" in tr and "solution/lon_rad" in tr:
            lats.append(tr["solution/lat_rad"].values), lons.append(tr["solution/lon_rad"].values)
    if not lats:
        return None
    lat, lon = np.concatenate(lats), np.concatenate(lons)
    ok = np.isfinite(lat) & np.isfinite(lon)
    if not ok.any():
        return None
    lat, lon = lat[ok], lon[ok]
    north_m = (lat.max() - lat.min()) * 6_371_000.0
    east_m = (lon.max() - lon.min()) * 6_371_000.0 * np.cos(np.mean(lat))
    extent = max(north_m, east_m, 200.0) * 1.15
    m_per_px_z0 = 156_543.03 * np.cos(np.mean(lat))
    return float(np.clip(np.log2(m_per_px_z0 * view_px / extent), 1.0, 18.0))


def _time_range(trial, traces) -> tuple[int, int] | None:
    ts = [(int(s.t_ns[0]), int(s.t_ns[-1])) for s in trial.streams.values() if len(s)]
    ts += [(int(s.t_ns[0]), int(s.t_ns[-1])) for tr in traces.values() for s in tr.series.values() if s.t_ns.size]
    if not ts:
        return None
    return min(a for a, _ in ts), max(b for _, b in ts)


def build_blueprint_for(plan: _Plan, trial, traces):
    from viz.blueprint import default_blueprint

    span = _time_range(trial, traces or {})
    outage = plan.outage_ns
    outage_range = None if outage is None or span is None else (int(outage), span[1])
    return default_blueprint(plan.paths, plan.method_groups, time_range_ns=span, outage_range_ns=outage_range,
                             ranges=plan.ranges, map_zoom=plan.map_zoom)


def send_plan(rec, plan: _Plan) -> None:
    for step in plan.steps:
        step(rec)


def write_rrd(trial, traces, summary, path, *, outage_start_ns: int | None = None,
              max_rate_hz: float | None = DEFAULT_MAX_RATE_HZ) -> int:
    """Write one replay as a Rerun recording with its default blueprint embedded; its size in bytes.

    Parameters
    ----------
    trial : nav.dataset.Trial
    traces : dict of method name -> nav.trace.Trace
    summary : the replay summary dict (``methods`` -> metrics), shown as ``/summary``
    path : the .rrd file to write (replaced if it exists)
    outage_start_ns : GNSS outage start, int ns UTC (default: the summary's, else the trial's mark)
    max_rate_hz : plot rate ceiling (see the module docstring); None keeps every sample (and no envelope)

    Returns
    -------
    int : the recording's size in bytes

    Raises
    ------
    viz.errors.VizError
        When the file cannot be written or nothing can be drawn.
    """
    import rerun as rr

    path = check_rrd_path(path)
    plan = plan_recording(trial, traces, summary, outage_start_ns=outage_start_ns, max_rate_hz=max_rate_hz)
    blueprint = build_blueprint_for(plan, trial, traces)
    rec = rr.RecordingStream(L.APPLICATION_ID, recording_id=str(uuid.uuid4()))
    tmp = path.with_name(path.name + ".partial")
    try:
        try:
            rec.save(tmp, default_blueprint=blueprint)
            send_plan(rec, plan)
            rec.flush()
            rec.disconnect()
        finally:
            del rec
        if not tmp.is_file() or tmp.stat().st_size == 0:
            raise VizError(f"{path}: Rerun wrote nothing (disk full?)")
        size = tmp.stat().st_size
        try:
            os.replace(tmp, path)
        except OSError as exc:
            raise VizError(f"{path}: {exc.strerror or exc}") from None
        return size
    finally:
        if tmp.is_file():  # a failed write leaves no half recording behind
            tmp.unlink()


def check_rrd_path(path) -> Path:
    """The .rrd path, if a recording can be written there; else one clear VizError (before any work is done)."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if path.is_dir():
        raise VizError(f"{path}: is a folder; give the recording's file name, e.g. {path / 'trial.rrd'}")
    if parent.exists() and not parent.is_dir():
        raise VizError(f"{path}: {parent} is a file, not a folder")
    if not parent.is_dir():
        raise VizError(f"{path}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK):
        raise VizError(f"{path}: folder {parent} is not writable")
    return path
