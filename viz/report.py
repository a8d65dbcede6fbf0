"""A static report for those who will not open a viewer: ``write_report``.

PNG figures like the paper's results section and a ``report.md`` that reads
like it:

``trajectory.png``
    the reference track, the GNSS leg drawn over it, each method's track from
    the outage start, the turns numbered; on the paper's kind of trial, circles
    of the paper's final error around the reference's end.
``horizontal_error.png``
    horizontal error in m and as a percentage of the distance run since the
    outage, the filter's own 3 sd envelope where a method gives one.
``north_east_error.png``, ``heading_error.png``
    errors with +/-3 sd bands from the filter's covariance.
``speed_error.png``
    one panel per method, the DVL alone behind it, the filter's +/-3 sd; where
    Method 1's position took the DVL's velocity, its speed filter's error too.
``bias_estimates.png``
    one panel per bias component (gyro in deg/h, accelerometer in m/s^2):
    each method's estimate with its +/-3 sd band, the truth when the trial has
    it; the y-axis from the first minute on, so the filter's start-up spike
    does not set it.
``consistency.png``
    NEES and NIS with their chi-square bounds (when a method gives them).

Every time-series figure shades the turns (the trial's ``turn`` annotations,
else turns found in the reference heading rate) and the paper's reported
values are dashed reference lines only when the trial is the paper's kind (a
``tokyo-bay`` scenario). A series with more samples than a figure can show
(:data:`MAX_POINTS`) is drawn as its bin means inside a min/max band
(:func:`viz.decimate.envelope`), so a 24-hour trial keeps its spikes.

Arithmetic done here, on the traces' arrays and the trial's streams (nav gives
no series for them): tracks into a local plane (``nav.earth.lla_to_ned``), the
distance run, the horizontal sd from the north and east sd, the speed sd from
the velocity sd, Method 1's speed filter error when its solution's speed is the
DVL's, and the chi-square bounds of a mean NEES.
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from viz import layout as L
from nav.spill import release_mapped
from viz.decimate import envelope
from viz.errors import NothingToDrawError, VizError

DPI = 110
#: at most this many points per line: a 9-inch figure at DPI 110 is about 900 px wide
MAX_POINTS = 2000
#: at most this many single points (dots) before they too become bin means and a min/max band
MAX_DOTS = 20000
#: the bias figure's y-axis is set by the data from this long after each series starts (the start-up transient)
SETTLE_S = 60.0
#: gyro biases are shown in deg/h everywhere in the report (figures and tables)
RAD_S_TO_DEG_H = 180.0 / math.pi * 3600.0

# matplotlib on a light background
REFERENCE = "#303030"
TRUTH = "#000000"
GNSS = "#2ca02c"
OUTAGE = "#d62728"
DVL = "#9a9a9a"
TURN = "#b0b0b0"
PAPER_STYLE = dict(ls="--", lw=1.3)
#: how a legend names the paper's values (drawn only on the paper's kind of trial)
PAPER_LABEL = "paper (Tokyo Bay)"


def _hex(c) -> str:
    return "#%02x%02x%02x" % tuple(c[:3])


def _colors(traces) -> dict[str, str]:
    names = list(traces)
    return {n: _hex(L.method_color(names, n)) for n in names}


#: the time axes' unit: (ns per unit, name); hours for a trial longer than LONG_TRIAL_S (set by write_report)
_TIME_UNIT = [60e9, "min"]
LONG_TRIAL_S = 3 * 3600.0
#: more turns than this are shaded but not numbered (a day at sea has hundreds)
MAX_NUMBERED_TURNS = 40


def _minutes(t_ns, t0_ns) -> np.ndarray:
    """Times on the time axes: minutes (hours on a long trial) from t0_ns."""
    return (np.asarray(t_ns, dtype=np.int64) - int(t0_ns)) / _TIME_UNIT[0]


def _xlabel(t0_is_outage: bool) -> str:
    since = "the GNSS outage" if t0_is_outage else "the trial start"
    return f"time since {since} ({_TIME_UNIT[1]})"


def _figure(nrows: int = 1, height: float = 3.6, sharex: bool = True, ncols: int = 1, width: float = 9.0):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(width, height * nrows), sharex=sharex, squeeze=False)
    return fig, [a for row in axes for a in row]


def _save(fig, out_dir: Path, name: str, written: list[Path], layout: bool = True) -> None:
    import matplotlib.pyplot as plt

    path = out_dir / name
    if layout:
        fig.tight_layout()
    _thin_turn_numbers(fig)
    try:
        fig.savefig(path, dpi=DPI, pil_kwargs={"compress_level": 1})  # zlib's fastest: files ~10 % larger
    except OSError as exc:
        raise VizError(f"{path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
        release_mapped()   # the pages the figure read of the traces on disk (a streamed replay's) let go
    written.append(path)


# ----------------------------------------------------------------------------------------------- the trial


def paper_kind(trial) -> bool:
    """Whether the trial is the paper's kind (a ``tokyo-bay`` scenario), so the paper's values may be drawn."""
    scenario = str((getattr(trial, "info", None) or {}).get("scenario", ""))
    return scenario.startswith("tokyo-bay")


def _reference_latlon(trial):
    truth = trial.streams.get("truth")
    if truth is not None and len(truth):
        return "truth", truth.t_ns, truth["lat_rad"], truth["lon_rad"]
    fix = trial.streams.get("gnss_fix")
    if fix is not None and len(fix):
        return "RTK GNSS", fix.t_ns, fix["lat_rad"], fix["lon_rad"]
    return None


#: the reference rows of a piece of :func:`distance_run`
DISTANCE_PIECE_ROWS = 1 << 16


def distance_run(trial, t0_ns, at: list | None = None) -> tuple[np.ndarray, np.ndarray] | None:
    """(t_ns, metres run over ground since t0_ns) along the reference track; None without one.

    ``at`` (a list of arrays of times, ns): the distance only at the reference rows around those times, and its
    first and last (:func:`nav.evaluate.bracket_rows`): ``np.interp`` to those times gives what it gives on every
    row, bit for bit, and ``[-1]`` is the whole distance. The track is summed a piece of rows at a time (the
    plane coordinates of each point its own, the running sum carried), so that a day of a 100 Hz truth costs a
    piece's temporaries."""
    from nav.earth import lla_to_ned
    from nav.evaluate import bracket_rows

    ref = _reference_latlon(trial)
    if ref is None or t0_ns is None:
        return None
    _, t, lat, lon = ref
    t = np.asarray(t, dtype=np.int64)
    first = int(np.searchsorted(t, t0_ns, "left"))
    if np.all(t[first:] >= t0_ns):   # sorted: the rows from t0_ns on are one span (views of it)
        t, lat, lon = t[first:], lat[first:], lon[first:]
    else:
        keep = t >= t0_ns
        t, lat, lon = t[keep], np.asarray(lat)[keep], np.asarray(lon)[keep]
    finite = np.isfinite(lat) & np.isfinite(lon)
    if not finite.all():
        t, lat, lon = t[finite], np.asarray(lat)[finite], np.asarray(lon)[finite]
    del finite
    if len(t) < 2:
        return None
    rows = np.arange(len(t)) if at is None else bracket_rows(t, at)
    d = np.empty(len(rows))
    lat0, lon0 = float(lat[0]), float(lon[0])
    prev, carry, k = None, 0.0, 0
    for a in range(0, len(t), DISTANCE_PIECE_ROWS):
        b = min(a + DISTANCE_PIECE_ROWS, len(t))
        la, lo = np.asarray(lat[a:b]), np.asarray(lon[a:b])
        p = lla_to_ned(la, lo, np.zeros(la.shape), lat0, lon0, 0.0)[:, :2]
        q = p if prev is None else np.vstack([prev, p])
        step = np.hypot(np.diff(q[:, 0]), np.diff(q[:, 1]))
        run = np.cumsum(np.r_[carry, step])          # one running sum, its additions in order
        run = run if prev is None else run[1:]       # the distance at rows a .. b-1
        m = int(np.searchsorted(rows, b, "left"))
        d[k:m] = run[rows[k:m] - a]
        k, prev, carry = m, p[-1:], float(run[-1])
        release_mapped()   # a truth on disk (a streamed replay's): the pages of this piece let go
    return t[rows], d


def turns(trial, min_rate_deg_s: float = 0.5, min_length_s: float = 20.0) -> tuple[list[tuple[int, int]], str]:
    """The trial's turns as (start_ns, end_ns), and where they came from.

    The ``turn`` annotations when the trial has them; else the spans where the
    reference heading rate (truth, else the gyrocompass) stays above
    ``min_rate_deg_s`` for at least ``min_length_s``.
    """
    marked = [(int(a.start_ns), int(a.end_ns)) for a in (trial.annotations or [])
              if a.label == "turn" and a.end_ns > a.start_ns]
    if marked:
        return sorted(marked), "the trial's turn annotations"
    rate = t = None
    truth = trial.streams.get("truth")
    if truth is not None and len(truth) > 2 and "yaw_rad" in truth:
        t = np.asarray(truth.t_ns, dtype=np.int64)
        rate = np.gradient(np.unwrap(np.asarray(truth["yaw_rad"], float)), t / 1e9)
        source = "the reference heading rate"
    else:
        hdg = trial.streams.get("heading")
        if hdg is not None and len(hdg) > 2 and "heading_rad" in hdg:
            t = np.asarray(hdg.t_ns, dtype=np.int64)
            rate = np.gradient(np.unwrap(np.asarray(hdg["heading_rad"], float)), t / 1e9)
            source = "the gyrocompass heading rate"
    if rate is None:
        return [], ""
    # a 10 s running mean, so that the roll of the sea does not cut one turn into many
    dt = np.median(np.diff(t)) / 1e9 if t.size > 1 else 1.0
    k = max(1, int(round(10.0 / max(dt, 1e-3))))
    smooth = np.convolve(np.nan_to_num(rate), np.ones(k) / k, mode="same")
    on = np.abs(smooth) > math.radians(min_rate_deg_s)
    edges = np.flatnonzero(np.diff(np.r_[0, on.astype(np.int8), 0]))
    spans = [(int(t[a]), int(t[min(b, t.size) - 1])) for a, b in zip(edges[::2], edges[1::2])]
    spans = [s for s in spans if (s[1] - s[0]) / 1e9 >= min_length_s]
    return spans, source if spans else ""


# ------------------------------------------------------------------------------------------ drawing helpers


def _line(ax, t_ns, y, t0, color, label=None, lw=1.2, band=True, **kw):
    """A series as a line, decimated to bin means inside a min/max band when it is too long to show."""
    y = np.asarray(y, dtype=np.float64)
    env = envelope(np.asarray(t_ns, dtype=np.int64), y, MAX_POINTS)
    t = _minutes(env.t, t0) if env.decimated else _minutes(t_ns, t0)
    ax.plot(t, env.mean, color=color, lw=lw, label=label, **kw)
    if env.decimated and band:
        ax.fill_between(t, env.lo, env.hi, color=color, alpha=0.25, lw=0)
    return env.decimated


def _band(ax, t_ns, lo, hi, t0, color, label=None, alpha=0.15):
    """A band between two series (e.g. +/-3 sd), decimated to the outer envelope (min of lo, max of hi)."""
    t_ns = np.asarray(t_ns, dtype=np.int64)
    elo = envelope(t_ns, np.asarray(lo, dtype=np.float64), MAX_POINTS)
    ehi = envelope(t_ns, np.asarray(hi, dtype=np.float64), MAX_POINTS)
    t = _minutes(elo.t, t0) if elo.decimated else _minutes(t_ns, t0)
    ax.fill_between(t, elo.lo, ehi.hi, color=color, alpha=alpha, lw=0, label=label)


def _mark_turns(ax, spans, t0, label=True, numbers=True):
    """Shade the turns; number them (as on the trajectory) at the top of the axes."""
    for i, (a, b) in enumerate(spans):
        ax.axvspan((a - t0) / _TIME_UNIT[0], (b - t0) / _TIME_UNIT[0], color=TURN, alpha=0.18, lw=0,
                   label="turn (numbered as on the trajectory)" if (label and i == 0) else None)
        if numbers and len(spans) <= MAX_NUMBERED_TURNS:
            ax.text((a + b - 2 * t0) / (2 * _TIME_UNIT[0]), 0.985, str(i + 1), transform=ax.get_xaxis_transform(),
                    ha="center", va="top", fontsize=7, color="#666666", clip_on=True, gid=TURN_NUMBER)


#: the gid of a turn's number on a time axis (:func:`_thin_turn_numbers`)
TURN_NUMBER = "turn-number"


def _thin_turn_numbers(fig) -> None:
    """A turn's number left out where it would overlap the one before it on its axes (turns close together on a
    long time axis: nine turns in the first hour of a 24-hour trial would be one smudge), so that every number
    shown can be read; the shading of every turn stays."""
    get = getattr(fig.canvas, "get_renderer", None)   # the report's Agg canvas
    if get is None:
        return
    renderer = get()
    for ax in fig.axes:
        last = None
        for text in sorted((t for t in ax.texts if t.get_gid() == TURN_NUMBER), key=lambda t: t.get_position()[0]):
            box = text.get_window_extent(renderer)
            if last is not None and box.x0 < last.x1 + 2.0:
                text.remove()
            else:
                last = box


def _outage_line(ax, t0_is_outage: bool):
    if t0_is_outage:
        ax.axvline(0.0, color=OUTAGE, lw=0.9, ls=":", label=None)


def _finish(ax, ylabel, legend=True, loc="best"):
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    if legend:
        ax.legend(loc=loc, fontsize=8, framealpha=0.85)


def _error_xlim(axes, series, t0):
    """The error figures' x-axis: the span the errors cover (the outage), not the whole trial."""
    lo = min(int(s.t_ns[0]) for s in series)
    hi = max(int(s.t_ns[-1]) for s in series)
    if hi > lo:
        pad = 0.01 * (hi - lo)
        for ax in axes:
            ax.set_xlim((lo - pad - t0) / _TIME_UNIT[0], (hi + pad - t0) / _TIME_UNIT[0])


#: the rows of a table read a piece at a time (:func:`_table_column`)
TABLE_PIECE_ROWS = 1 << 16


def _table_column(values, j: int) -> np.ndarray:
    """Column ``j`` of a (N, K) table as float64, read a piece of rows at a time and the pages read of a table on
    disk let go after each (a column of a row-major table touches every page of it: a day of Method 2's sd
    table is 100 MB of pages, of which a column is 7 MB)."""
    out = np.empty(values.shape[0])
    for a in range(0, values.shape[0], TABLE_PIECE_ROWS):
        out[a:a + TABLE_PIECE_ROWS] = values[a:a + TABLE_PIECE_ROWS, j]
        release_mapped()
    return out


def _state_sd(trace, label: str):
    """(t_ns, sd) of one error state by its column label in any ``sd`` table; None if absent.

    The labels are those of Method 2's error state (nav.method2: ``dp_n``, ``dp_e`` position, ``phi_d``
    heading, ``dv_n``, ``dv_e`` velocity); a method without them gets no envelope, and the figure says so.
    """
    for s in trace.series.values():
        if s.role == "sd" and s.labels and label in s.labels and s.t_ns.size:
            return s.t_ns, _table_column(s.values, s.labels.index(label))
    return None


# -------------------------------------------------------------------------------------------------- figures


def _trajectory(trial, traces, outage_ns, spans, paper, out_dir, written) -> None:
    from nav.earth import lla_to_ned
    from viz.tables import paper_max_error

    ref = _reference_latlon(trial)
    tracks = {}
    for n, tr in traces.items():
        if "solution/lat_rad" in tr and "solution/lon_rad" in tr:
            s_lat, s_lon = tr["solution/lat_rad"], tr["solution/lon_rad"]
            keep = np.ones(s_lat.t_ns.size, bool) if outage_ns is None else s_lat.t_ns >= outage_ns
            if keep.any():
                tracks[n] = (np.asarray(s_lat.values)[keep], np.asarray(s_lon.values)[keep])
    if ref is None and not tracks:
        return
    if ref is not None:
        lat0, lon0 = float(ref[2][0]), float(ref[3][0])
    else:
        first = next(iter(tracks.values()))
        lat0, lon0 = float(first[0][0]), float(first[1][0])

    def ne(lat, lon):
        lat, lon = np.asarray(lat, float), np.asarray(lon, float)
        release_mapped()   # a thinned track of a truth on disk still touched every page of it: let go
        p = lla_to_ned(lat, lon, np.zeros(np.shape(lat)), lat0, lon0, 0.0)
        return p[..., 0], p[..., 1]

    def thin(*arrays):
        k = max(1, arrays[0].shape[0] // 20000)  # a track is a curve: 20 000 vertices are finer than the pixels
        return [a[::k] for a in arrays]

    fig, (ax,) = _figure(1, height=7.5)
    colors = _colors(traces)
    if ref is not None:
        kind, t, lat, lon = ref
        t = np.asarray(t, dtype=np.int64)
        n_, e_ = ne(*thin(np.asarray(lat), np.asarray(lon)))
        ax.plot(e_ / 1e3, n_ / 1e3, color=REFERENCE, lw=1.2, label=f"reference ({kind})", zorder=2)
        for i, (a, b) in enumerate(spans if len(spans) <= MAX_NUMBERED_TURNS else ()):
            j = int(np.clip(np.searchsorted(t, (a + b) // 2), 0, t.size - 1))
            tn, te = ne(lat[j], lon[j])
            ax.annotate(str(i + 1), (te / 1e3, tn / 1e3), textcoords="offset points", xytext=(6, 6), fontsize=8,
                        color="#555555", zorder=6,
                        bbox=dict(boxstyle="circle,pad=0.15", fc="white", ec=TURN, lw=0.8))
        if outage_ns is not None:
            i = int(np.clip(np.searchsorted(t, outage_ns), 0, len(t) - 1))
            on, oe = ne(lat[i], lon[i])
            ax.plot(oe / 1e3, on / 1e3, "o", color=OUTAGE, ms=9, label="GNSS outage start", zorder=8)
        end_n, end_e = ne(lat[-1], lon[-1])
        ax.plot(end_e / 1e3, end_n / 1e3, "*", color=REFERENCE, ms=12, label="reference end", zorder=8)
        if paper:
            phi = np.linspace(0, 2 * np.pi, 200)
            for n in traces:
                r, row = paper_max_error(n)
                if r is None:
                    continue
                ax.plot((end_e + r * np.sin(phi)) / 1e3, (end_n + r * np.cos(phi)) / 1e3, color=colors[n],
                        alpha=0.7, zorder=3, **PAPER_STYLE,
                        label=f"{PAPER_LABEL}, {row}: final error {r:.0f} m (around the end)")
    drawn = {}
    for n, (lat, lon) in tracks.items():
        n_, e_ = ne(*thin(lat, lon))
        drawn[n] = (n_, e_)
        ax.plot(e_ / 1e3, n_ / 1e3, color=colors[n], lw=1.4, label=f"{L.method_title(n)} (from the outage)", zorder=4)
        ax.plot(e_[-1] / 1e3, n_[-1] / 1e3, "s", color=colors[n], ms=7, zorder=8)
    fix = trial.streams.get("gnss_fix")
    if fix is not None and len(fix):
        leg = fix.between(None, outage_ns) if outage_ns is not None else fix
        if len(leg):
            n_, e_ = ne(*thin(np.asarray(leg["lat_rad"]), np.asarray(leg["lon_rad"])))
            # over the tracks: on the leg every method follows the GNSS and would hide it
            ax.plot(e_ / 1e3, n_ / 1e3, color=GNSS, lw=3.5, alpha=0.75, zorder=7, solid_capstyle="round",
                    label="GNSS leg (before the outage)" if outage_ns is not None else "GNSS fixes")
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    off_view = []
    if ref is not None and drawn:
        # a method that runs away would shrink the reference to a dot: keep the view on the reference
        rn, re_ = ne(*thin(np.asarray(ref[2]), np.asarray(ref[3])))
        size = max(np.ptp(rn), np.ptp(re_), 200.0)
        margin = max(0.5 * size, max((paper_max_error(n)[0] or 0.0) for n in traces) if paper else 0.0) + 100.0
        box = (re_.min() - margin, re_.max() + margin, rn.min() - margin, rn.max() + margin)
        for n, (n_, e_) in drawn.items():
            if (e_.min() < box[0] or e_.max() > box[1] or n_.min() < box[2] or n_.max() > box[3]) and (
                    np.hypot(n_ - np.clip(n_, box[2], box[3]), e_ - np.clip(e_, box[0], box[1])).max() > size):
                off_view.append(f"{L.method_title(n)} (ends {np.hypot(n_[-1] - end_n, e_[-1] - end_e) / 1e3:.1f} km "
                                "off the reference)")
        if off_view:
            ax.set_xlim(box[0] / 1e3, box[1] / 1e3)
            ax.set_ylim(box[2] / 1e3, box[3] / 1e3)
    ax.set_aspect("equal", adjustable="box" if off_view else "datalim")
    ax.grid(alpha=0.3)
    if spans:
        ax.plot([], [], "o", mfc="white", mec=TURN, color="#555555", label="turn n (numbered as on the time axes)")
    ax.legend(loc="best", fontsize=8, framealpha=0.85)
    title = "Trajectory" + ("" if ref is None else f": reference ({ref[0]}) and each method")
    if off_view:
        title += "\nthe view is kept on the reference; beyond it: " + ", ".join(off_view)
    ax.set_title(title, fontsize=11)
    _save(fig, out_dir, "trajectory.png", written)


def _error_figure_base(traces, key, t0):
    have = {n: tr[key] for n, tr in traces.items() if key in tr and tr[key].values.ndim == 1 and tr[key].t_ns.size}
    return have


def distance_percentages(trial, traces, t0) -> dict[str, tuple[float, float, float, np.ndarray, np.ndarray]]:
    """{method: (final %, max %, distance run m, t_ns, error in % of distance run)}, from 100 m run on.

    {} without a reference track.
    """
    series = [s for tr in traces.values() if (s := tr.series.get("error/horizontal_m")) is not None
              and s.values.ndim == 1 and s.t_ns.size]
    run = distance_run(trial, t0, at=[s.t_ns for s in series])
    if run is None:
        return {}
    tr_ns, d = run
    out = {}
    for n, tr in traces.items():
        s = tr.series.get("error/horizontal_m")
        if s is None or s.values.ndim != 1 or not s.t_ns.size:
            continue
        dist = np.interp(s.t_ns.astype(np.float64), tr_ns.astype(np.float64), d)
        ok = dist >= 100.0  # a percentage of the first few metres says nothing
        if ok.any():
            p = 100.0 * np.asarray(s.values, float)[ok] / dist[ok]
            out[n] = (float(p[-1]), float(np.nanmax(p)), float(dist[-1]), s.t_ns[ok], p)
    return out


def _horizontal(trial, traces, t0, t0_is_outage, spans, paper, out_dir, written) -> None:
    """Horizontal error in m and in % of distance run."""
    from viz.tables import paper_max_error

    have = _error_figure_base(traces, "error/horizontal_m", t0)
    if not have:
        return {}
    run = distance_run(trial, t0, at=[]) if t0_is_outage else None   # its whole distance: the last row
    colors = _colors(traces)
    fig, axes = _figure(2 if run is not None else 1, height=3.4)
    ax = axes[0]
    _mark_turns(ax, spans, t0)
    no_sd = []
    for n, s in have.items():
        _line(ax, s.t_ns, s.values, t0, colors[n], L.method_title(n))
        sn, se = _state_sd(traces[n], "dp_n"), _state_sd(traces[n], "dp_e")
        if sn is not None and se is not None and np.array_equal(sn[0], se[0]):
            keep = sn[0] >= s.t_ns[0]
            sd = np.hypot(sn[1], se[1])[keep]
            _band(ax, sn[0][keep], np.zeros(sd.size), 3.0 * sd, t0, colors[n], alpha=0.13,
                  label=f"{L.method_title(n)}: 0 to its filter's 3 sd (3·√(σN²+σE²))")
        else:
            no_sd.append(L.method_title(n))
    if paper:
        for n in have:
            r, row = paper_max_error(n)
            if r is not None:
                ax.axhline(r, color=colors[n], alpha=0.8, **PAPER_STYLE, label=f"{PAPER_LABEL}, {row}: {r:.0f} m in 1 h")
    title = "Horizontal position error over the GNSS outage"
    if no_sd:
        title += f" ({', '.join(no_sd)}: no position sd in its output)"
    ax.set_title(title, fontsize=10)
    ax.set_ylim(bottom=0)
    _outage_line(ax, t0_is_outage)
    _finish(ax, "horizontal error (m)")
    pct = distance_percentages(trial, traces, t0) if run is not None else {}
    if run is not None:
        ax2 = axes[1]
        _mark_turns(ax2, spans, t0, label=False)
        d = run[1]
        for n, (_final, _max, _dist, t_ok, p) in pct.items():
            _line(ax2, t_ok, p, t0, colors[n], L.method_title(n))
        ax2.set_ylim(bottom=0)
        ax2.set_title(f"The same as a percentage of the distance run since the outage "
                      f"({d[-1] / 1e3:.1f} km in all; from 100 m on)", fontsize=10)
        _finish(ax2, "error / distance run (%)")
    _error_xlim(axes, have.values(), t0)
    axes[-1].set_xlabel(_xlabel(t0_is_outage))
    _save(fig, out_dir, "horizontal_error.png", written)


#: the paper's Method 1 final latitude / longitude errors (section 2.3, Fig. 11)
PAPER_M1_FINAL_NE = (873.0, -357.0)


def _north_east(traces, t0, t0_is_outage, spans, paper, out_dir, written) -> None:
    keys = (("error/north_m", "dp_n", "north error (m)", 0), ("error/east_m", "dp_e", "east error (m)", 1))
    if not any(k in tr for tr in traces.values() for k, *_ in keys):
        return
    colors = _colors(traces)
    fig, axes = _figure(2, height=3.1)
    for ax, (key, state, label, j) in zip(axes, keys):
        _mark_turns(ax, spans, t0, label=(j == 0))
        for n, tr in traces.items():
            if key not in tr or not tr[key].t_ns.size:
                continue
            s = tr[key]
            _line(ax, s.t_ns, s.values, t0, colors[n], L.method_title(n))
            sd = _state_sd(tr, state)
            if sd is not None:
                keep = sd[0] >= s.t_ns[0]
                _band(ax, sd[0][keep], -3 * sd[1][keep], 3 * sd[1][keep], t0, colors[n], alpha=0.13,
                      label=f"{L.method_title(n)}: its filter's ±3 sd")
            if paper and n.startswith("method1"):
                ax.axhline(PAPER_M1_FINAL_NE[j], color=colors[n], alpha=0.8, **PAPER_STYLE,
                           label=f"{PAPER_LABEL}, Method 1: final {label.split()[0]} error {PAPER_M1_FINAL_NE[j]:+.0f} m")
        ax.axhline(0.0, color="#999999", lw=0.8)
        _outage_line(ax, t0_is_outage)
        _finish(ax, label)
    axes[0].set_title("North and east position error (estimate minus reference)", fontsize=10)
    _error_xlim(axes, [tr[k] for tr in traces.values() for k, *_ in keys if k in tr and tr[k].t_ns.size], t0)
    axes[-1].set_xlabel(_xlabel(t0_is_outage))
    _save(fig, out_dir, "north_east_error.png", written)


#: the paper's max heading errors over the hour: Method 1 (section 2.3, Fig. 8), Method 2 (section 4.1, Fig. 13)
PAPER_HEADING_DEG = {"method1": (15.0, "Method 1: max 15 deg in 1 h"), "method2": (11.1, "Method 2: max 11.1 deg")}


def _heading(traces, t0, t0_is_outage, spans, paper, out_dir, written) -> None:
    have = _error_figure_base(traces, "error/heading_rad", t0)
    if not have:
        return
    colors = _colors(traces)
    fig, (ax,) = _figure(1, height=3.8)
    _mark_turns(ax, spans, t0)
    no_sd = []
    for n, s in have.items():
        _line(ax, s.t_ns, np.degrees(np.asarray(s.values, float)), t0, colors[n], L.method_title(n))
        sd = _state_sd(traces[n], "phi_d")
        if sd is not None:
            keep = sd[0] >= s.t_ns[0]
            v = np.degrees(3 * sd[1][keep])
            _band(ax, sd[0][keep], -v, v, t0, colors[n], alpha=0.13, label=f"{L.method_title(n)}: its filter's ±3 sd")
        else:
            no_sd.append(L.method_title(n))
        key = "method1" if n.startswith("method1") else "method2" if n.startswith("method2") and "heading" not in n \
            else None
        if paper and key:
            v, text = PAPER_HEADING_DEG[key]
            ax.axhline(v, color=colors[n], alpha=0.8, **PAPER_STYLE, label=f"{PAPER_LABEL}, {text} (±)")
            ax.axhline(-v, color=colors[n], alpha=0.8, **PAPER_STYLE)
    ax.axhline(0.0, color="#999999", lw=0.8)
    _outage_line(ax, t0_is_outage)
    title = "Heading error (estimate minus reference)"
    if no_sd:
        title += f"; {', '.join(no_sd)}: no heading sd over the outage"
    ax.set_title(title, fontsize=10)
    _finish(ax, "heading error (deg)")
    _error_xlim([ax], have.values(), t0)
    ax.set_xlabel(_xlabel(t0_is_outage))
    _save(fig, out_dir, "heading_error.png", written)


#: the paper's INS/DVL minus FOG ranges over the hour (section 4.1, Fig. 12), deg
PAPER_ATTITUDE_DEG = {"roll": (-0.9, 1.1), "pitch": (-0.69, 0.62)}


def _tilt_sd(trace, axis: str):
    """(t_ns, sd) of the roll or pitch error from the tilt error states (``phi_n``, ``phi_e``) and the heading.

    δroll = cos ψ φN + sin ψ φE and δpitch = −sin ψ φN + cos ψ φE for small angles (Groves 2013, 5.6); the
    states' correlation is not in the trace, so it is left out. None without those states.
    """
    sn, se = _state_sd(trace, "phi_n"), _state_sd(trace, "phi_e")
    h = trace.series.get("solution/heading_rad")
    if sn is None or se is None or h is None or not np.array_equal(sn[0], se[0]) or not h.t_ns.size:
        return None
    psi = np.interp(sn[0].astype(np.float64), h.t_ns.astype(np.float64), np.unwrap(np.asarray(h.values, float)))
    c, s = np.cos(psi), np.sin(psi)
    if axis == "roll":
        return sn[0], np.hypot(c * sn[1], s * se[1])
    return sn[0], np.hypot(s * sn[1], c * se[1])


def _attitude(trial, traces, t0, t0_is_outage, spans, paper, out_dir, written) -> None:
    """attitude_error.png: roll and pitch minus the FOG (the paper's Fig. 12) and minus the reference, ±3 sd.

    Without truth the reference of ``error/roll_rad`` is the FOG itself (nav.evaluate), so that line is left out
    when the FOG's is drawn.
    """
    truth = trial.streams.get("truth")
    has_truth = truth is not None and len(truth) > 0
    rows = [("roll", "attitude/roll_error_rad", "error/roll_rad"), ("pitch", "attitude/pitch_error_rad",
                                                                    "error/pitch_rad")]
    if not any(k in tr for tr in traces.values() for _, a, b in rows for k in (a, b)):
        return
    colors = _colors(traces)
    fig, axes = _figure(2, height=3.0)
    have = []
    for ax, (axis, fog_key, ref_key) in zip(axes, rows):
        _mark_turns(ax, spans, t0, label=ax is axes[0])
        for n, tr in traces.items():
            c = colors[n]
            mine = []
            if fog_key in tr and tr[fog_key].t_ns.size:
                s = tr[fog_key]
                _line(ax, s.t_ns, np.degrees(np.asarray(s.values, float)), t0, c, f"{L.method_title(n)} minus FOG")
                mine.append(s)
            if ref_key in tr and tr[ref_key].t_ns.size and (has_truth or fog_key not in tr):
                s = tr[ref_key]
                _line(ax, s.t_ns, np.degrees(np.asarray(s.values, float)), t0, "#303030",
                      f"{L.method_title(n)} minus reference", lw=0.8, band=False, alpha=0.8)
                mine.append(s)
            sd = _tilt_sd(tr, axis) if mine else None
            if sd is not None:
                keep = sd[0] >= min(int(m.t_ns[0]) for m in mine)
                v = np.degrees(3 * sd[1][keep])
                _band(ax, sd[0][keep], -v, v, t0, c, alpha=0.15, label=f"{L.method_title(n)}: its filter's ±3 sd")
            have += mine
        if paper:
            lo, hi = PAPER_ATTITUDE_DEG[axis]
            ax.axhline(hi, color="#666666", **PAPER_STYLE,
                       label=f"{PAPER_LABEL}: Method 2 minus FOG, {lo:+.2f} to {hi:+.2f} deg")
            ax.axhline(lo, color="#666666", **PAPER_STYLE)
        ax.axhline(0.0, color="#999999", lw=0.8)
        _outage_line(ax, t0_is_outage)
        ax.set_title(f"{axis.capitalize()} error", fontsize=10)
        _finish(ax, f"{axis} error (deg)")
    if have:
        _error_xlim(axes, have, t0)
    axes[-1].set_xlabel(_xlabel(t0_is_outage))
    _save(fig, out_dir, "attitude_error.png", written)


#: the paper's speed figures (section 2.3, Fig. 10): sd and max of the error, speed KF and DVL alone
PAPER_SPEED = {"kf_sd": 0.09, "kf_max": 0.53, "dvl_sd": 0.11, "dvl_max": 0.8}


def _speed_sd(trace):
    """(t_ns, sd of the speed) from the filter's own sd: the speed KF's along-track sd, else the INS's
    north/east velocity sd projected on the direction of motion."""
    s = trace.series.get("speed_kf/sd")
    if s is not None and s.labels and s.role == "sd":
        for lab in ("vx_mps", "vx"):
            if lab in s.labels:
                return s.t_ns, _table_column(s.values, s.labels.index(lab))
    sn, se = _state_sd(trace, "dv_n"), _state_sd(trace, "dv_e")
    v = trace.series.get("solution/v_n_mps")
    if sn is None or se is None or v is None or not np.array_equal(sn[0], v.t_ns):
        return None
    vn, ve = _table_column(v.values, 0), _table_column(v.values, 1)
    sp = np.hypot(vn, ve)
    with np.errstate(invalid="ignore", divide="ignore"):
        sd = np.where(sp > 0.2, np.hypot(vn * sn[1], ve * se[1]) / sp, np.hypot(sn[1], se[1]))
    return sn[0], sd


def speed_filter_error(trace):
    """(t_ns, error) of Method 1's speed filter against the reference speed, when the solution's speed is not
    the filter's (``velocity_model`` "dvl": the dead reckoning took the DVL's own velocity); else None.

    The reference speed is the solution's speed less its error at the error's epochs (nav.evaluate gives no
    reference speed series), interpolated to the filter's steps within them.
    """
    if trace.summary.get("velocity_model") != "dvl":
        return None
    kf, sol, err = (trace.series.get(k) for k in ("speed_kf/speed_mps", "solution/speed_mps", "error/speed_mps"))
    if kf is None or sol is None or err is None or err.t_ns.size < 2:
        return None
    i = np.searchsorted(sol.t_ns, err.t_ns)
    if np.any(i >= sol.t_ns.size) or not np.array_equal(sol.t_ns[i], err.t_ns):
        return None
    ref = np.asarray(sol.values[i], float) - np.asarray(err.values, float)
    k = (kf.t_ns >= err.t_ns[0]) & (kf.t_ns <= err.t_ns[-1])
    if not k.any():
        return None
    return kf.t_ns[k], np.asarray(kf.values[k], float) - np.interp(kf.t_ns[k], err.t_ns, ref)


def _speed(traces, summary, t0, t0_is_outage, spans, paper, out_dir, written) -> None:
    have = _error_figure_base(traces, "error/speed_mps", t0)
    if not have:
        return
    colors = _colors(traces)
    methods = (summary or {}).get("methods") or {}
    dvl = next((tr["error/dvl_speed_mps"] for tr in traces.values() if "error/dvl_speed_mps" in tr), None)
    fig, axes = _figure(len(have), height=3.2, width=13.0)
    lims = []
    for ax, (n, s) in zip(axes, have.items()):
        _mark_turns(ax, spans, t0, label=ax is axes[0])
        m = methods.get(n, {})
        if dvl is not None and dvl.t_ns.size:
            dsd = m.get("dvl_speed_error_sd_mps")
            lab = "DVL alone" + (f" (sd {dsd:.3f} m/s)" if isinstance(dsd, float) else "")
            env = envelope(dvl.t_ns, np.asarray(dvl.values, float), MAX_DOTS)
            if env.decimated:
                tt = _minutes(env.t, t0)
                ax.fill_between(tt, env.lo, env.hi, color=DVL, alpha=0.35, lw=0, label=lab + ", min/max per bin")
            else:
                ax.plot(_minutes(dvl.t_ns, t0), dvl.values, ".", color=DVL, ms=2.5, label=lab, zorder=1)
        sd = _speed_sd(traces[n])
        kf_err = speed_filter_error(traces[n])
        if sd is not None:
            keep = sd[0] >= s.t_ns[0]
            _band(ax, sd[0][keep], -3 * sd[1][keep], 3 * sd[1][keep], t0, colors[n], alpha=0.18,
                  label="its speed filter's ±3 sd" if kf_err is not None else "its filter's ±3 sd")
        esd = m.get("speed_error_sd_mps")
        used = ", the DVL's velocity in use" if kf_err is not None else ""
        _line(ax, s.t_ns, s.values, t0, colors[n] if kf_err is None else "#505050",
              L.method_title(n) + used + (f" (sd {esd:.3f} m/s)" if isinstance(esd, float) else ""),
              lw=1.0 if kf_err is None else 0.7)
        if kf_err is not None:      # the filter the paper reports (its Fig. 10), though the position took the DVL's
            _line(ax, kf_err[0], kf_err[1], t0, colors[n],
                  f"{L.method_title(n)}'s speed filter, not in use (sd {float(np.std(kf_err[1])):.3f} m/s)", lw=1.0)
        if paper and n.startswith("method1"):
            v = PAPER_SPEED["kf_max"]
            ax.axhline(v, color=colors[n], alpha=0.8, **PAPER_STYLE,
                       label=f"{PAPER_LABEL}, speed KF: max {v} m/s (sd {PAPER_SPEED['kf_sd']})")
            ax.axhline(-v, color=colors[n], alpha=0.8, **PAPER_STYLE)
        if paper and dvl is not None:
            v = PAPER_SPEED["dvl_max"]
            ax.axhline(v, color="#666666", alpha=0.8, **PAPER_STYLE,
                       label=f"{PAPER_LABEL}, DVL alone: max {v} m/s (sd {PAPER_SPEED['dvl_sd']})")
            ax.axhline(-v, color="#666666", alpha=0.8, **PAPER_STYLE)
        ax.axhline(0.0, color="#999999", lw=0.8)
        _outage_line(ax, t0_is_outage)
        ax.set_title(f"Speed error, {L.method_title(n)} (estimate minus reference)", fontsize=10)
        _finish(ax, "speed error (m/s)", legend=False)
        # beside the panel: inside, it hid the last turns' errors
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, framealpha=0.85)
        lims.append(ax.get_ylim())
    lo, hi = min(a for a, _ in lims), max(b for _, b in lims)
    for ax in axes:
        ax.set_ylim(lo, hi)  # the same scale in each panel, so the methods compare by eye
    _error_xlim(axes, have.values(), t0)
    axes[-1].set_xlabel(_xlabel(t0_is_outage))
    _save(fig, out_dir, "speed_error.png", written)


# ---------------------------------------------------------------------------------------------- biases

#: a bias's unit as stored -> (what it is, unit shown, scale, the truth stream column)
_BIAS_KINDS = {
    "rad/s": ("gyro bias", "deg/h", RAD_S_TO_DEG_H, "gyro_bias_b"),
    "m/s^2": ("accelerometer bias", "m/s²", 1.0, "accel_bias_b"),
}
_AXES = ("x", "y", "z")


def bias_panels(traces) -> dict[tuple[str, str, str], dict]:
    """The bias figure's panels: {(kind, axis, method): {"lines", "updates", "unit", "scale", "truth"}}.

    Every ``estimate`` on a ``bias`` panel (nav.trace) goes on the panel of its
    component and method: a K-column gyro bias on its x, y, z panels, a 1-D
    yaw-rate bias (Method 1's) on z; the estimates of one method and component
    share a panel (Method 1's direction KF on the GNSS leg, then the bias in
    use over the outage). An estimate that is ``of`` another (the DZUPT updates
    of the bias in use) is drawn as points on that estimate's panel, not as a
    panel of its own. One method per panel, so that each panel's y-axis fits
    that method's estimate and band.
    """
    from viz.recording import sd_bands

    panels: dict[tuple[str, str, str], dict] = {}
    where: dict[tuple[str, str], list[tuple[str, str, str]]] = {}
    pending = []
    for n, tr in traces.items():
        bands = sd_bands(tr.series)
        for name, s in tr.series.items():
            if s.panel != "bias" or s.role != "estimate" or s.t_ns.shape[0] == 0 \
                    or not np.issubdtype(s.values.dtype, np.floating):
                continue
            if s.of is not None and s.of in tr.series:
                pending.append((n, name, s))
                continue
            kind, unit, scale, truth = _BIAS_KINDS.get(s.unit.strip(), (L.strip_unit_suffix(name.split("/")[-1])
                                                                        .replace("_", " "), *L.display_unit(s.unit),
                                                                        None))
            v = np.asarray(s.values, dtype=np.float64).reshape(s.values.shape[0], -1)
            band = bands.get(name)
            sd = None if band is None else np.asarray(band[0], dtype=np.float64).reshape(v.shape)
            if v.shape[1] == 1:
                cols = [(0, "z" if truth == "gyro_bias_b" else "")]
            else:
                labels = s.labels or tuple(str(j) for j in range(v.shape[1]))
                cols = list(enumerate(labels))
            for j, axis in cols:
                p = panels.setdefault((kind, axis, n), {"lines": [], "updates": [], "unit": unit, "scale": scale,
                                                       "truth": truth})
                p["lines"].append({"method": n, "name": name, "t_ns": s.t_ns, "v": v[:, j],
                                   "sd": None if sd is None else sd[:, j]})
                where.setdefault((n, name), []).append((kind, axis, n))
    for n, name, s in pending:
        for key in where.get((n, s.of), []):
            panels[key]["updates"].append({"method": n, "name": name, "t_ns": s.t_ns,
                                           "v": np.asarray(s.values, float).reshape(-1)})
    order = {v[0]: i for i, v in enumerate(_BIAS_KINDS.values())}
    return dict(sorted(panels.items(), key=lambda kv: (order.get(kv[0][0], 99), kv[0][0], kv[0][1],
                                                       L.method_sort_key(kv[0][2]))))


def _line_label(method: str, name: str, t_ns, outage_ns) -> str:
    """``Method 1: direction KF (GNSS leg)``: the method, the series' group, and when it runs if not throughout."""
    text = f"{L.method_title(method)}: {L.group_title(name.split('/', 1)[0])}"
    if outage_ns is not None and len(t_ns):
        if int(t_ns[-1]) <= outage_ns:
            text += " (GNSS leg)"
        elif int(t_ns[0]) >= outage_ns:
            text += " (over the outage)"
    return text


def settled_limits(items, settle_s: float = SETTLE_S, pad: float = 0.12) -> tuple[float, float] | None:
    """y-limits from samples at least settle_s after each series' start: [(t_ns, lo, hi)] -> (lo, hi)."""
    lows, highs = [], []
    for t_ns, lo, hi in items:
        t_ns = np.asarray(t_ns, dtype=np.int64)
        if not t_ns.size:
            continue
        keep = t_ns >= t_ns[0] + int(settle_s * 1e9)
        if not keep.any():
            keep = np.ones(t_ns.size, bool)
        a, b = np.asarray(lo, float)[keep], np.asarray(hi, float)[keep]
        a, b = a[np.isfinite(a)], b[np.isfinite(b)]
        if a.size:
            lows.append(a.min())
        if b.size:
            highs.append(b.max())
    if not lows or not highs:
        return None
    lo, hi = min(lows), max(highs)
    span = hi - lo
    if span <= 1e-9 * max(1.0, abs(lo), abs(hi)):  # a constant: a window around it, not a 1e-14 axis
        span = max(abs(hi), 1.0) * 0.2
    return lo - pad * span, hi + pad * span


def bias_figure(trial, traces, t0, t0_is_outage: bool = True, spans=()):
    """The bias figure: (matplotlib figure, {"truth": drawn, "limits": {panel key: (lo, hi)}, "axes": {key: ax}}).

    None when no method puts a series on a ``bias`` panel. The caller saves and closes the figure.
    """
    panels = bias_panels(traces)
    if not panels:
        return None
    colors = _colors(traces)
    outage_ns = t0 if t0_is_outage else None
    truth_stream = trial.streams.get("truth_imu_error")
    has_truth = truth_stream is not None and len(truth_stream) > 0
    kinds = list(dict.fromkeys(k[0] for k in panels))
    per_kind = {kind: [k for k in panels if k[0] == kind] for kind in kinds}
    ncols = min(2, len(kinds)) if len(panels) > 3 else 1
    if ncols == 2:
        # gyro in the left column, accelerometer (and any further kind) in the right
        left, right = per_kind[kinds[0]], [k for kind in kinds[1:] for k in per_kind[kind]]
        nrows = max(len(left), len(right))
        slots = [(r * 2, k) for r, k in enumerate(left)] + [(r * 2 + 1, k) for r, k in enumerate(right)]
    else:
        nrows = len(panels)
        slots = list(enumerate(panels))
    fig, axes = _figure(nrows, height=2.45, ncols=ncols, width=13.0 if ncols == 2 else 9.0, sharex=True)
    used, limits, where = set(), {}, {}
    for idx, key in slots:
        ax = axes[idx]
        used.add(idx)
        where[key] = ax
        p = panels[key]
        kind, axis, method = key
        scale = p["scale"]
        _mark_turns(ax, spans, t0, label=idx == slots[0][0])
        lim_items = []
        for line in p["lines"]:
            c = colors[line["method"]]
            v = line["v"] * scale
            _line(ax, line["t_ns"], v, t0, c, _line_label(line["method"], line["name"], line["t_ns"], outage_ns),
                  lw=1.4, zorder=3)
            if line["sd"] is not None:
                sd = line["sd"] * scale
                _band(ax, line["t_ns"], v - 3 * sd, v + 3 * sd, t0, c, alpha=0.25, label="estimate ±3 sd")
                lim_items.append((line["t_ns"], v - 3 * sd, v + 3 * sd))
            else:
                lim_items.append((line["t_ns"], v, v))
        for up in p["updates"]:
            c = colors[up["method"]]
            ax.plot(_minutes(up["t_ns"], t0), up["v"] * scale, "o", mfc="white", mec=c, ms=4, mew=1.0, zorder=5,
                    label=f"{L.method_title(up['method'])}: each {L.group_title(up['name'].split('/', 1)[0])} update")
            lim_items.append((up["t_ns"], up["v"] * scale, up["v"] * scale))
        if has_truth and p["truth"] in truth_stream and axis in _AXES:
            tv = np.asarray(truth_stream[p["truth"]], float)
            tv = tv[:, _AXES.index(axis)] if tv.ndim == 2 else tv
            _line(ax, truth_stream.t_ns, tv * scale, t0, TRUTH, "truth (the simulator's bias)", lw=0.8, band=False,
                  alpha=0.75, zorder=2)
            lim_items.append((truth_stream.t_ns, tv * scale, tv * scale))
        lim = settled_limits(lim_items)
        if lim is not None:
            ax.set_ylim(*lim)
            limits[key] = lim
        _outage_line(ax, t0_is_outage)
        ax.set_title(f"{L.method_title(method)}: {kind} {axis}".strip() + f" ({p['unit']})", fontsize=10)
        _finish(ax, p["unit"], legend=False)
    for i, ax in enumerate(axes):
        if i not in used:
            ax.set_visible(False)
    xl = _xlabel(t0_is_outage)
    for i in range(ncols):
        col = [j for j in used if j % ncols == i]
        if col:
            axes[max(col)].set_xlabel(xl)
            axes[max(col)].xaxis.set_tick_params(labelbottom=True)
    handles, labels = {}, []
    for ax in axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in handles:
                handles[lab] = h
                labels.append(lab)
    fig.legend([handles[lab] for lab in labels], labels, loc="lower center", ncol=min(4, len(labels)), fontsize=8,
               frameon=False)
    note = ("truth: the simulator's additive bias (its scale factor and g-sensitivity are not in it)" if has_truth
            else "no bias truth in this trial (only a simulated trial knows its sensors' biases): "
                 "each estimate with its own ±3 sd only")
    fig.suptitle(f"Bias estimates, ±3 sd; each y-axis from {SETTLE_S:.0f} s after the series' start on "
                 f"(the start-up transient is clipped)\n{note}", fontsize=10)
    rows_of_legend = math.ceil(len(labels) / min(4, max(1, len(labels))))
    fig.tight_layout(rect=(0, 0.025 * rows_of_legend + 0.01, 1, 1))
    return fig, {"truth": has_truth, "limits": limits, "axes": where}


def _biases(trial, traces, t0, t0_is_outage, spans, out_dir, written) -> dict:
    made = bias_figure(trial, traces, t0, t0_is_outage, spans)
    if made is None:
        return {}
    fig, info = made
    _save(fig, out_dir, "bias_estimates.png", written, layout=False)
    return info


#: the paper's DVL mounting values: the yaw misalignment Method 2 used "after several experiments" (section 3.2)
#: and the DVL's catalogue accuracy, 0.2 % of the measured value (Table 3)
PAPER_DVL = {"misalignment_yaw_rad": (math.radians(2.6), "Method 2's fixed misalignment 2.6 deg"),
             "scale_error": (0.002, "DVL catalogue accuracy ±0.2 % (Table 3)")}


def _calibration(trial, traces, t0, t0_is_outage, spans, paper, out_dir, written) -> bool:
    """dvl_calibration.png: each method's DVL mounting estimates (``dvl_mount`` group) with ±3 sd, against truth."""
    from viz.recording import sd_bands

    truth = trial.streams.get("truth_dvl_error")
    has_truth = truth is not None and len(truth) > 0
    rows = []
    for n, tr in traces.items():
        bands = sd_bands(tr.series)
        for name, s in tr.series.items():
            if name.split("/", 1)[0] != "dvl_mount" or s.role != "estimate" or s.values.ndim != 1 \
                    or not s.t_ns.size or not np.issubdtype(s.values.dtype, np.floating):
                continue
            rows.append((n, name, s, bands.get(name)))
    if not rows:
        return False
    colors = _colors(traces)
    fig, axes = _figure(len(rows), height=2.8)
    for ax, (n, name, s, band) in zip(axes, rows):
        stem = name.split("/", 1)[1]
        unit, scale = L.series_unit(s.unit, stem)
        if not unit and "scale" in stem:
            unit, scale = "%", 100.0
        c = colors[n]
        _mark_turns(ax, spans, t0, label=ax is axes[0])
        v = np.asarray(s.values, float) * scale
        _line(ax, s.t_ns, v, t0, c, f"{L.method_title(n)}: estimate", lw=1.4, zorder=3)
        items = [(s.t_ns, v, v)]
        if band is not None:
            sd = np.asarray(band[0], float) * scale
            _band(ax, s.t_ns, v - 3 * sd, v + 3 * sd, t0, c, alpha=0.25, label="estimate ±3 sd")
            items = [(s.t_ns, v - 3 * sd, v + 3 * sd)]
        if has_truth and stem in truth:
            tv = np.asarray(truth[stem], float) * scale
            _line(ax, truth.t_ns, tv, t0, TRUTH, "truth (the simulator's)", lw=1.0, band=False, zorder=2)
            items.append((truth.t_ns, tv, tv))
        if paper and stem in PAPER_DVL:
            ref, text = PAPER_DVL[stem]
            ref *= scale
            ax.axhline(ref, color="#666666", **PAPER_STYLE, label=f"{PAPER_LABEL}: {text}")
            if stem == "scale_error":
                ax.axhline(-ref, color="#666666", **PAPER_STYLE)
            items.append((s.t_ns[:1], np.array([ref]), np.array([ref])))
        lim = settled_limits(items)
        if lim is not None:
            ax.set_ylim(*lim)
        _outage_line(ax, t0_is_outage)
        what = L.strip_unit_suffix(stem).replace("_", " ")
        ax.set_title(f"{L.method_title(n)}: DVL {what} ({unit or '-'})"
                     + ("" if has_truth else "; no truth in this trial"), fontsize=10)
        _finish(ax, unit or "-")
    axes[-1].set_xlabel(_xlabel(t0_is_outage))
    _save(fig, out_dir, "dvl_calibration.png", written)
    return True


# ------------------------------------------------------------------------------------------ consistency


def chi2_mean_bounds(dof: int, count: int, level: float = 0.95) -> tuple[float, float]:
    """The two-sided bounds of the mean of `count` independent chi-square(dof) samples (Bar-Shalom 5.4.2)."""
    from scipy.stats import chi2

    a = (1.0 - level) / 2.0
    return float(chi2.ppf(a, dof * count) / count), float(chi2.ppf(1 - a, dof * count) / count)


#: the window of the windowed NEES/NIS means when the method names none (its summary's ``nis_window_s``)
WINDOW_S = 60.0


def window_means(t_ns, v, dof: int | None, window_s: float) -> dict:
    """Means of a NEES/NIS over consecutive windows of window_s, each with the 95 % bounds for its epoch count.

    Returns {"t_ns": window centres, "mean", "count", "lo", "hi", "outside": how many windows' means are
    outside their bounds}; the bounds are NaN without a dimension.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    v = np.asarray(v, dtype=np.float64)
    ok = np.isfinite(v)
    t_ns, v = t_ns[ok], v[ok]
    if not t_ns.size:
        return {"t_ns": t_ns, "mean": v, "count": np.zeros(0, int), "lo": v, "hi": v, "outside": 0}
    k = ((t_ns - t_ns[0]) // int(window_s * 1e9)).astype(np.int64)
    starts = np.flatnonzero(np.r_[True, k[1:] != k[:-1]])
    count = np.diff(np.r_[starts, k.size])
    mean = np.add.reduceat(v, starts) / count
    centre = t_ns[0] + (k[starts] * window_s + window_s / 2) * 1e9
    if dof:
        from scipy.stats import chi2

        lo, hi = chi2.ppf(0.025, dof * count) / count, chi2.ppf(0.975, dof * count) / count
        outside = int(np.sum((mean < lo) | (mean > hi)))
    else:
        lo = hi = np.full(count.size, np.nan)
        outside = 0
    return {"t_ns": centre.astype(np.int64), "mean": mean, "count": count, "lo": lo, "hi": hi, "outside": outside}


def consistency_items(traces) -> list[dict]:
    """Each NEES/NIS series: method, name, samples, dof, the single-sample bounds, the bounds of its mean, and its
    window means (:func:`window_means`, over the method's NIS window, else :data:`WINDOW_S`)."""
    from scipy.stats import chi2

    out = []
    for n, tr in traces.items():
        w = tr.summary.get("nis_window_s")
        window_s = float(w) if isinstance(w, (int, float)) and not isinstance(w, bool) and w > 0 else WINDOW_S
        for name, s in tr.series.items():
            if s.role != "statistic" or s.values.ndim != 1 or not s.t_ns.size:
                continue
            v = np.asarray(s.values, float)
            v = v[np.isfinite(v)]
            if not v.size:
                continue
            dof = _dof(tr, name, s)
            bounds = s.bounds
            if bounds is None and dof:
                bounds = (float(chi2.ppf(0.025, dof)), float(chi2.ppf(0.975, dof)))
            mean_bounds = chi2_mean_bounds(dof, v.size) if dof else None
            out.append({"method": n, "name": name, "series": s, "count": int(v.size), "mean": float(v.mean()),
                        "dof": dof, "bounds": bounds, "mean_bounds": mean_bounds, "window_s": window_s,
                        "windows": window_means(s.t_ns, s.values, dof, window_s),
                        "inside": float(np.mean((v >= bounds[0]) & (v <= bounds[1]))) if bounds else None})
    # NEES (against the truth) before NIS (against the measurements), each method in order
    return sorted(out, key=lambda it: (L.method_sort_key(it["method"]), "nees" not in it["name"].split("/")[-1]))


def _dof(trace, name, s) -> int | None:
    """The degrees of freedom of a NEES/NIS: the summary's ``<group>_dof``, else the bounds' chi-square, else None."""
    from scipy.stats import chi2

    stem = name.split("/")[-1]
    for key in (f"{stem}_dof", f"{name.replace('/', '_')}_dof"):
        v = trace.summary.get(key)
        if isinstance(v, (int, float)) and v > 0:
            return int(v)
    if s.bounds is not None:
        for k in range(1, 60):
            if abs(chi2.ppf(0.975, k) - s.bounds[1]) < 1e-3 * s.bounds[1]:
                return k
    return None


_STAT_TITLES = {"nees": "NEES, all error states", "nees_nav": "NEES, attitude, velocity and position",
                "nis": "NIS", "position_nis": "NIS, GNSS position", "velocity_nis": "NIS, GNSS velocity"}


def stat_title(name: str, dof: int | None) -> str:
    group, _, stem = name.partition("/")
    base = _STAT_TITLES.get(stem, stem.replace("_", " "))
    if stem == "nis":
        base = f"NIS, {L.group_title(group)} update"
    return base + (f" ({dof} degrees of freedom)" if dof else "")


def _consistency(items, colors, t0, t0_is_outage, spans, out_dir, written) -> None:
    if not items:
        return
    fig, axes = _figure(len(items), height=2.6, width=13.0)
    for ax, it in zip(axes, items):
        s = it["series"]
        c = colors.get(it["method"], _hex(L.palette(0)))
        v = np.asarray(s.values, float)
        _mark_turns(ax, spans, t0, label=False)
        env = envelope(s.t_ns, v, MAX_DOTS)
        if env.decimated:
            tt = _minutes(env.t, t0)
            ax.fill_between(tt, np.maximum(env.lo, 1e-3), env.hi, color=c, alpha=0.25, lw=0, label="min/max per bin")
            ax.plot(tt, env.mean, color=c, lw=1.0, label="mean per bin")
        else:
            ax.plot(_minutes(s.t_ns, t0), v, ".", color=c, ms=2, label="each epoch")
        if it["bounds"]:
            lo, hi = it["bounds"]
            ax.axhline(lo, color="#444444", ls="--", lw=1.0, label=f"95 % of one epoch: [{lo:.2f}, {hi:.2f}]")
            ax.axhline(hi, color="#444444", ls="--", lw=1.0)
        if it["dof"]:
            ax.axhline(it["dof"], color="#2ca02c", lw=1.0, label=f"expected mean: {it['dof']}")
        w = it["windows"]
        if w["mean"].size:
            tw = _minutes(w["t_ns"], t0)
            ax.step(tw, w["mean"], where="mid", color="#1a1a1a", lw=1.2,
                    label=f"mean over each {it['window_s']:.0f} s window")
            if it["dof"]:
                ax.step(tw, w["lo"], where="mid", color="#1a1a1a", lw=0.8, ls=":",
                        label=f"95 % bounds of a {it['window_s']:.0f} s mean (for its epoch count)")
                ax.step(tw, w["hi"], where="mid", color="#1a1a1a", lw=0.8, ls=":")
        ax.axhline(it["mean"], color=OUTAGE, lw=1.0, ls="-.", label=f"this run's mean: {it['mean']:.3g}")
        ax.set_yscale("log")
        _outage_line(ax, t0_is_outage)
        ax.set_title(f"{L.method_title(it['method'])}: {stat_title(it['name'], it['dof'])}", fontsize=10)
        _finish(ax, "normalized (-)", legend=False)
        ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False)  # beside: the data fill it
    axes[-1].set_xlabel(_xlabel(t0_is_outage))
    _save(fig, out_dir, "consistency.png", written)


def consistency_markdown(items) -> str:
    """What the NEES and NIS say, in words: dimension, the 95 % bounds for the number of epochs, above or below."""
    if not items:
        return ""
    lines = [
        "The normalized estimation error squared (NEES) is e' P^-1 e: the filter's error against the truth, "
        "weighed by the covariance the filter claims for it. The normalized innovation squared (NIS) is the same "
        "for a measurement's innovation against its predicted covariance, and needs no truth. For a consistent "
        "filter each is chi-square distributed with as many degrees of freedom as it has components (the "
        "*dimension*): its mean should equal the dimension. The mean over N epochs of a consistent filter lies, "
        "95 % of the time, between chi2(2.5 %, N x dim) / N and chi2(97.5 %, N x dim) / N (Bar-Shalom, Li and "
        "Kirubarajan 2001, section 5.4.2). Above the upper bound the filter is *overconfident*: its error is larger "
        "than its covariance says (by about the square root of mean / dimension in sd); below the lower bound it is "
        "*pessimistic*, its sd larger than its error. Successive epochs are correlated, so the bound for N epochs is "
        "narrower than it would be for N independent draws: read a mean just outside it with care, one many times "
        "the dimension as a real inconsistency.",
        "",
        "| method | statistic | dimension | epochs N | mean | 95 % bounds of the mean for N "
        "| one epoch in its 95 % bounds | windows outside their bounds | verdict |",
        "|---|---|---:|---:|---:|---|---:|---:|---|",
    ]
    for it in items:
        mb = it["mean_bounds"]
        if mb is None:
            verdict, bounds = "dimension unknown: no verdict", "-"
        else:
            bounds = f"{mb[0]:.3g} to {mb[1]:.3g}"
            what = "error" if "nees" in it["name"].split("/")[-1] else "innovation"
            if it["mean"] > mb[1]:
                verdict = (f"above: overconfident, the {what} about {math.sqrt(it['mean'] / it['dof']):.1f}x "
                           "the sd the filter gives it")
            elif it["mean"] < mb[0]:
                verdict = (f"below: pessimistic, the sd the filter gives about "
                           f"{math.sqrt(it['dof'] / max(it['mean'], 1e-12)):.1f}x the {what}")
            else:
                verdict = "inside: consistent"
        inside = "-" if it["inside"] is None else f"{100 * it['inside']:.0f} %"
        w = it["windows"]
        wins = "-" if not it["dof"] else f"{w['outside']} of {w['mean'].size} ({it['window_s']:.0f} s)"
        lines.append(f"| {L.method_title(it['method'])} | {stat_title(it['name'], None)} | {it['dof'] or '-'} | "
                     f"{it['count']} | {it['mean']:.3g} | {bounds} | {inside} | {wins} | {verdict} |")
    example = next((it for it in items if it["dof"] and it["windows"]["count"].size), None)
    lines += ["", "A consistent filter has 95 % of its epochs inside the one-epoch bounds (the dashed lines of "
              "consistency.png), and 95 % of its window means inside the bounds for their epoch count (the dotted "
              "steps; the same formula with N the epochs in the window)."]
    if example is not None:
        n = int(np.median(example["windows"]["count"]))
        lo, hi = chi2_mean_bounds(example["dof"], n)
        lines[-1] += (f" For example {stat_title(example['name'], None)} of {L.method_title(example['method'])}, "
                      f"dimension {example['dof']}, {n} epochs in a {example['window_s']:.0f} s window: "
                      f"{lo:.3g} to {hi:.3g}.")
    return "\n".join(lines)


# ------------------------------------------------------------------------------------------------- report


def check_report_dir(out_dir) -> Path:
    """The report folder, if one can be made there; else one clear VizError (before any work is done)."""
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise VizError(f"{out}: exists and is not a folder (-o names the folder the report is written into)")
    for up in out.parents:
        if up.exists():
            if not up.is_dir():
                raise VizError(f"{out}: {up} is a file, not a folder")
            break
    return out


def write_report(trial, traces, summary, out_dir, *, missing: list[str] | None = None,
                 figures: bool = True) -> list[Path]:
    """Write the report's PNG figures and ``report.md`` into out_dir (created if needed).

    Parameters
    ----------
    trial : nav.dataset.Trial
    traces : dict of method name -> nav.trace.Trace
    summary : the replay summary dict
    out_dir : folder for the files
    missing : methods asked for but not available (named in the table as not run)
    figures : False writes report.md alone (its tables and text; no PNG)

    Returns
    -------
    The files written, figures first, report.md last.

    Raises
    ------
    viz.errors.VizError when the folder cannot be written or nothing can be drawn.
    """
    out = check_report_dir(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise VizError(f"{out}: {exc.strerror or exc}") from None
    if not os.access(out, os.W_OK):
        raise VizError(f"{out}: folder is not writable")
    traces = dict(sorted((traces or {}).items(), key=lambda kv: L.method_sort_key(kv[0])))
    summary = summary or {}
    outage = summary.get("outage_start_ns", trial.outage_start_ns)
    if not traces and _reference_latlon(trial) is None:
        raise NothingToDrawError("nothing to report: no traces and no track in the trial")
    t0_is_outage = outage is not None
    t0 = outage if outage is not None else trial.start_ns
    if t0 is None:
        starts = [int(s.t_ns[0]) for tr in traces.values() for s in tr.series.values() if s.t_ns.size]
        t0 = min(starts) if starts else 0
    ends = [int(s.t_ns[-1]) for tr in traces.values() for s in tr.series.values() if s.t_ns.size]
    span_s = ((max(ends) if ends else (trial.end_ns or t0)) - t0) / 1e9
    _TIME_UNIT[:] = [3600e9, "h"] if span_s > LONG_TRIAL_S else [60e9, "min"]
    try:
        return _write(trial, traces, summary, out, missing, outage, t0, t0_is_outage, figures)
    finally:
        _TIME_UNIT[:] = [60e9, "min"]


def _write(trial, traces, summary, out, missing, outage, t0, t0_is_outage, draw: bool) -> list[Path]:
    from viz.tables import UNITS_NOTE, annotations_markdown, card_markdown, method_figures_markdown, \
        results_markdown

    paper = paper_kind(trial)
    spans, spans_source = turns(trial)
    written: list[Path] = []
    figures: list[tuple[str, str, str]] = []

    def note(title: str, before: int, text: str = "") -> None:
        if len(written) > before:
            figures.append((title, written[-1].name, text))

    items = consistency_items(traces)
    pct = distance_percentages(trial, traces, t0) if t0_is_outage else {}
    bias_info: dict = {}
    if draw:
        n = len(written)
        _trajectory(trial, traces, outage, spans, paper, out, written)
        note("Trajectory", n, "The reference track, the GNSS leg (green, drawn over the tracks), each method's track "
             "from the outage start (squares: where each ends)" + (", the turns numbered" if spans else "")
             + (", and circles of the paper's final error around the reference's end." if paper else "."))
        n = len(written)
        _horizontal(trial, traces, t0, t0_is_outage, spans, paper, out, written)
        note("Horizontal position error", n, "In metres, and as a percentage of the distance run since the outage. "
             "The shaded envelope is the filter's own 3 sd where the method gives a position covariance.")
        n = len(written)
        _north_east(traces, t0, t0_is_outage, spans, paper, out, written)
        note("North and east position error", n, "With the filter's ±3 sd bands where it gives them"
             + (" and the paper's Method 1 final errors (873 m north, -357 m east, its Fig. 11)." if paper else "."))
        n = len(written)
        _heading(traces, t0, t0_is_outage, spans, paper, out, written)
        note("Heading error", n, "With the filter's ±3 sd (its heading error state) where it gives one"
             + ("; the paper's maxima (Method 1 15 deg, Fig. 8; Method 2 11.1 deg, Fig. 13) dashed." if paper else "."))
        n = len(written)
        _attitude(trial, traces, t0, t0_is_outage, spans, paper, out, written)
        note("Roll and pitch error", n, "The INS's roll and pitch minus the FOG (the paper's Fig. 12) and minus the "
             "reference, with the filter's ±3 sd from its tilt error states"
             + ("; the paper's ranges against the FOG dashed (roll -0.9 to 1.1 deg, pitch -0.69 to 0.62 deg)."
                if paper else "."))
        n = len(written)
        _speed(traces, summary, t0, t0_is_outage, spans, paper, out, written)
        note("Speed error", n, "One panel per method on the same scale, the DVL alone (grey) behind it, the filter's "
             "±3 sd" + ("; the paper's maxima dashed (speed KF 0.53 m/s, DVL alone 0.8 m/s, Fig. 10)."
                        if paper else "."))
        n = len(written)
        bias_info = _biases(trial, traces, t0, t0_is_outage, spans, out, written)
        note("Bias estimates", n, "Each method's bias estimate per axis with its ±3 sd band"
             + (", against the truth" if bias_info.get("truth") else "; this trial has no truth, so none is drawn")
             + f". Gyro biases in deg/h. The y-axis is set by the data from {SETTLE_S:.0f} s after each series' start, "
               "so the filter's start-up transient (clipped) does not hide the estimate and its band.")
        n = len(written)
        _calibration(trial, traces, t0, t0_is_outage, spans, paper, out, written)
        note("DVL calibration", n, "Each method's DVL mounting estimates (scale error, yaw misalignment) with ±3 sd"
             + (", against the truth" if (trial.streams.get("truth_dvl_error") is not None
                                         and len(trial.streams["truth_dvl_error"])) else "; no truth in this trial")
             + ("; the paper's fixed 2.6 deg misalignment and the DVL's ±0.2 % catalogue accuracy dashed."
                if paper else "."))
        n = len(written)
        _consistency(items, _colors(traces), t0, t0_is_outage, spans, out, written)
        note("Consistency", n, "NEES and NIS per epoch (log scale) with their one-epoch 95 % chi-square bounds, the "
             "expected mean (the dimension) and this run's mean; explained in the section Consistency above.")

    truth = trial.streams.get("truth")
    has_truth = truth is not None and len(truth) > 0
    md = ["# seatrial report", ""]
    scenario = (getattr(trial, "info", None) or {}).get("scenario")
    md.append(results_markdown(summary, missing=missing, distance=pct, details=False))
    if missing:
        md += ["", "Not run (not available in this version): " + ", ".join(L.method_title(m) for m in missing)]
    md += ["", "## How to read this report", ""]
    if paper:
        md.append(f"This trial is the paper's kind (scenario `{scenario}`: Fukuda et al., Sensors 2021, 1 h "
                  "without GNSS in Tokyo Bay): the paper's reported values are drawn on the figures the paper also "
                  "shows (trajectory, heading, speed and position error) as dashed lines, named in the legends.")
    else:
        md.append(("This trial is not the paper's kind" + (f" (scenario `{scenario}`)" if scenario else "")
                   + ": the paper's values are kept in the tables above for orientation but not drawn on the "
                     "figures, which would compare two different voyages."))
    md.append("")
    simulated = str((getattr(trial, "info", None) or {}).get("generator", "")).startswith("seatrial.sim")
    if has_truth and simulated:
        md.append("Truth: the trial is simulated and has it; errors are against it, and the bias estimates are "
                  "drawn against the simulator's biases.")
    elif has_truth:
        md.append("Truth: the trial has a reference trajectory (its truth stream); errors are against it. Sensor "
                  "biases are not known on a real trial: the bias figure shows each estimate with its own ±3 sd "
                  "and no truth.")
    else:
        ref = str(summary.get("reference") or "reference")
        ref_name = {"rtk-gnss": "RTK GNSS"}.get(ref, ref)
        md.append(f"Truth: this trial has none; errors are against the {ref_name}, "
                  "and no truth is drawn on the estimate figures (the bias figure shows each estimate with its own "
                  "±3 sd and says so).")
    if spans:
        md += ["", f"Turns ({len(spans)}, from {spans_source}) are shaded grey on every time axis and numbered on "
                   "the trajectory."]
    md += ["", UNITS_NOTE + " Times in the figures are " + ("hours" if _TIME_UNIT[1] == "h" else "minutes")
           + (" from the GNSS outage start." if t0_is_outage else " from the trial start.")]
    if items:
        md += ["", "## Consistency", "", consistency_markdown(items)]
    per_method = method_figures_markdown(summary)
    if per_method:
        md += ["", "## Each method's own figures", "", per_method]
    card = card_markdown(getattr(trial, "card", {}))
    if card:
        md += ["", "## The trial (dataset card)", "", card]
    notes = annotations_markdown(trial.annotations, outage)
    if notes:
        md += ["", "## Annotations", "", "Minutes from the GNSS outage start." if outage is not None else "", "", notes]
    md += ["", "## Figures", ""]
    for title, name, text in figures:
        md += [f"### {title}", "", text, "", f"![{title}]({name})", ""]
    report = out / "report.md"
    try:
        report.write_text("\n".join(md), encoding="utf-8")
    except OSError as exc:
        raise VizError(f"{report}: {exc.strerror or exc}") from None
    written.append(report)
    return written
