"""A static report for those who will not open a viewer: ``write_report``.

PNG figures like the paper's (trajectory, horizontal error over time per
method, north/east error, heading error, speed error, bias estimates) and a
``report.md`` with the paper's table of results next to this run's. Draws what
the traces hold; the only arithmetic is putting tracks into a local plane
(``nav.earth.lla_to_ned``) and times into minutes since the outage.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from viz import layout as L
from viz.errors import NothingToDrawError, VizError

DPI = 110


def _hex(c) -> str:
    return "#%02x%02x%02x" % tuple(c[:3])


def _colors(traces) -> dict[str, str]:
    names = list(traces)
    return {n: _hex(L.method_color(names, n)) for n in names}


# matplotlib on a light background: the viewer's light grey reference would vanish
REFERENCE = "#303030"
GNSS = "#2ca02c"
OUTAGE = "#d62728"
DVL = "#8c8c8c"


def _minutes(t_ns, t0_ns) -> np.ndarray:
    return (np.asarray(t_ns, dtype=np.int64) - int(t0_ns)) / 60e9


def _figure(nrows: int = 1, height: float = 3.6, sharex: bool = True):
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, 1, figsize=(9.0, height * nrows), sharex=sharex, squeeze=False)
    return fig, [a[0] for a in axes]


def _save(fig, out_dir: Path, name: str, written: list[Path]) -> None:
    import matplotlib.pyplot as plt

    path = out_dir / name
    fig.tight_layout()
    try:
        fig.savefig(path, dpi=DPI)
    except OSError as exc:
        raise VizError(f"{path}: {exc.strerror or exc}") from None
    finally:
        plt.close(fig)
    written.append(path)


def _reference_latlon(trial):
    truth = trial.streams.get("truth")
    if truth is not None and len(truth):
        return "truth", truth.t_ns, truth["lat_rad"], truth["lon_rad"]
    fix = trial.streams.get("gnss_fix")
    if fix is not None and len(fix):
        return "RTK GNSS", fix.t_ns, fix["lat_rad"], fix["lon_rad"]
    return None


def _trajectory(trial, traces, outage_ns, out_dir, written) -> None:
    from nav.earth import lla_to_ned

    ref = _reference_latlon(trial)
    tracks = {n: (tr["solution/lat_rad"].values, tr["solution/lon_rad"].values) for n, tr in traces.items()
              if "solution/lat_rad" in tr and "solution/lon_rad" in tr}
    if ref is None and not tracks:
        return
    if ref is not None:
        lat0, lon0 = float(ref[2][0]), float(ref[3][0])
    else:
        first = next(iter(tracks.values()))
        lat0, lon0 = float(first[0][0]), float(first[1][0])

    def ne(lat, lon):
        p = lla_to_ned(np.asarray(lat), np.asarray(lon), np.zeros(np.shape(lat)), lat0, lon0, 0.0)
        return p[..., 0], p[..., 1]

    fig, (ax,) = _figure(1, height=7.0)
    if ref is not None:
        kind, t, lat, lon = ref
        k = max(1, len(t) // 20000)
        n_, e_ = ne(lat[::k], lon[::k])
        ax.plot(e_ / 1e3, n_ / 1e3, color=REFERENCE, lw=1.2, label=f"reference ({kind})")
        fix = trial.streams.get("gnss_fix")
        if fix is not None and len(fix) and outage_ns is not None:
            leg = fix.between(None, outage_ns)
            if len(leg):
                n_, e_ = ne(leg["lat_rad"], leg["lon_rad"])
                ax.plot(e_ / 1e3, n_ / 1e3, color=GNSS, lw=3.0, alpha=0.6, label="GNSS available")
        if outage_ns is not None:
            i = int(np.clip(np.searchsorted(t, outage_ns), 0, len(t) - 1))
            n_, e_ = ne(lat[i], lon[i])
            ax.plot(e_ / 1e3, n_ / 1e3, "o", color=OUTAGE, ms=9, label="GNSS outage start", zorder=5)
    colors = _colors(traces)
    for n, (lat, lon) in tracks.items():
        n_, e_ = ne(lat, lon)
        ax.plot(e_ / 1e3, n_ / 1e3, color=colors[n], lw=1.5, label=L.method_title(n))
        ax.plot(e_[-1] / 1e3, n_[-1] / 1e3, "s", color=colors[n], ms=6)
    ax.set_xlabel("east (km)")
    ax.set_ylabel("north (km)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    ax.set_title("Trajectory")
    _save(fig, out_dir, "trajectory.png", written)


def _series_plot(traces, key: str, t0, title: str, ylabel: str, out_dir, name: str, written,
                 scale: float = 1.0, extra=None) -> bool:
    have = {n: tr[key] for n, tr in traces.items() if key in tr and tr[key].values.ndim == 1}
    if not have:
        return False
    colors = _colors(traces)
    fig, (ax,) = _figure(1)
    if extra is not None:
        extra(ax)
    for n, s in have.items():
        ax.plot(_minutes(s.t_ns, t0), np.asarray(s.values, float) * scale, color=colors[n], lw=1.2,
                label=L.method_title(n))
    ax.set_xlabel("time since the GNSS outage (min)")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    _save(fig, out_dir, name, written)
    return True


def _north_east(traces, t0, out_dir, written) -> None:
    if not any("error/north_m" in tr or "error/east_m" in tr for tr in traces.values()):
        return
    colors = _colors(traces)
    fig, axes = _figure(2, height=3.0)
    for ax, key, label in zip(axes, ("error/north_m", "error/east_m"), ("north error (m)", "east error (m)")):
        for n, tr in traces.items():
            if key in tr:
                ax.plot(_minutes(tr[key].t_ns, t0), tr[key].values, color=colors[n], lw=1.2, label=L.method_title(n))
        ax.axhline(0.0, color="#999999", lw=0.8)
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        ax.legend(loc="best")
    axes[0].set_title("North and east position error")
    axes[-1].set_xlabel("time since the GNSS outage (min)")
    _save(fig, out_dir, "north_east_error.png", written)


def _bias_series(traces) -> list[tuple[str, str, object, np.ndarray | None]]:
    """(method, name, series, sd) of every series a method puts on a ``bias`` panel (nav.trace), with its sd band."""
    from viz.recording import sd_bands

    out = []
    for n, tr in traces.items():
        bands = sd_bands(tr.series)
        for name, s in tr.series.items():
            if s.panel != "bias" or s.role != "estimate" or s.t_ns.shape[0] == 0 \
                    or not np.issubdtype(s.values.dtype, np.floating):
                continue
            band = bands.get(name)
            out.append((n, name, s, None if band is None else band[0]))
    return out


def _biases(traces, t0, out_dir, written, max_panels: int = 6) -> None:
    items = _bias_series(traces)[:max_panels]
    if not items:
        return
    colors = _colors(traces)
    fig, axes = _figure(len(items), height=2.6)
    for ax, (method, name, s, sd) in zip(axes, items):
        rest = name.split("/", 1)[1] if "/" in name else name
        v = np.asarray(s.values, dtype=np.float64)
        v = v.reshape(v.shape[0], -1)
        if s.values.ndim == 2 and s.labels:
            labels = list(s.labels)
            units = [L.series_unit(s.unit, rest if s.unit.strip() else lab) for lab in labels]
        else:
            labels = [""]
            units = [L.series_unit(s.unit, rest)]
        t = _minutes(s.t_ns, t0)
        sdv = None if sd is None else np.asarray(sd, dtype=np.float64).reshape(v.shape)
        for j, lab in enumerate(labels):
            unit, scale = units[j]
            c = colors[method] if len(labels) == 1 else _hex(L.palette(j))
            marker = "o" if s.t_ns.shape[0] < 200 else None
            ax.plot(t, v[:, j] * scale, color=c, lw=1.2, marker=marker, ms=3,
                    label=L.strip_unit_suffix(lab) if lab else "estimate" + (" (each update)" if marker else ""))
            if sdv is not None:
                lo, hi = (v[:, j] - 3 * sdv[:, j]) * scale, (v[:, j] + 3 * sdv[:, j]) * scale
                ax.fill_between(t, lo, hi, color=c, alpha=0.15, lw=0, label="±3 sd" if j == 0 else None)
        ax.set_ylabel(units[0][0] or "-")
        ax.set_title(f"{L.method_title(method)}: {L.series_label(name.replace('/', ' '), units[0][0])}", fontsize=10)
        ax.grid(alpha=0.3)
        ax.axvline(0.0, color=OUTAGE, lw=0.8, ls="--")
        ax.legend(loc="best", fontsize=8)
    axes[-1].set_xlabel("time since the GNSS outage (min)")
    _save(fig, out_dir, "bias_estimates.png", written)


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


def write_report(trial, traces, summary, out_dir, *, missing: list[str] | None = None) -> list[Path]:
    """Write the report's PNG figures and ``report.md`` into out_dir (created if needed).

    Parameters
    ----------
    trial : nav.dataset.Trial
    traces : dict of method name -> nav.trace.Trace
    summary : the replay summary dict
    out_dir : folder for the files
    missing : methods asked for but not available (named in the table as not run)

    Returns
    -------
    The files written, figures first, report.md last.

    Raises
    ------
    viz.errors.VizError when the folder cannot be written or nothing can be drawn.
    """
    from viz.tables import annotations_markdown, card_markdown, results_markdown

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
    if outage is None:
        starts = [int(s.t_ns[0]) for tr in traces.values() for s in tr.series.values() if s.t_ns.size]
        outage = min(starts) if starts else None
    if not traces and _reference_latlon(trial) is None:
        raise NothingToDrawError("nothing to report: no traces and no track in the trial")
    t0 = outage if outage is not None else trial.start_ns
    written: list[Path] = []
    figures: list[tuple[str, str]] = []

    def note(title: str, before: int) -> None:
        if len(written) > before:
            figures.append((title, written[-1].name))

    n = len(written)
    _trajectory(trial, traces, outage, out, written)
    note("Trajectory: reference, GNSS leg and each method's track", n)
    n = len(written)
    _series_plot(traces, "error/horizontal_m", t0, "Horizontal position error", "horizontal error (m)", out,
                 "horizontal_error.png", written)
    note("Horizontal position error over the outage (paper Figs. of section 4)", n)
    n = len(written)
    _north_east(traces, t0, out, written)
    note("North and east error", n)
    n = len(written)
    _series_plot(traces, "error/heading_rad", t0, "Heading error", "heading error (deg)", out, "heading_error.png",
                 written, scale=180.0 / np.pi)
    note("Heading error against the reference", n)
    n = len(written)
    dvl = next((tr["error/dvl_speed_mps"] for tr in traces.values() if "error/dvl_speed_mps" in tr), None)

    def dvl_alone(ax):
        if dvl is not None:
            ax.plot(_minutes(dvl.t_ns, t0), dvl.values, ".", color=DVL, ms=2, label="DVL alone")

    _series_plot(traces, "error/speed_mps", t0, "Speed error", "speed error (m/s)", out, "speed_error.png", written,
                 extra=dvl_alone)
    note("Speed error: speed KF / INS against the DVL alone", n)
    n = len(written)
    _biases(traces, t0, out, written)
    note("Bias estimates (with ±3 sd where the filter gives its sd)", n)

    md = ["# seatrial report", ""]
    md.append(results_markdown(summary, missing=missing))
    if missing:
        md += ["", "Not run (not available in this version): " + ", ".join(L.method_title(m) for m in missing)]
    card = card_markdown(getattr(trial, "card", {}))
    if card:
        md += ["", "## The trial (dataset card)", "", card]
    notes = annotations_markdown(trial.annotations, outage)
    if notes:
        md += ["", "## Annotations", "", "Minutes from the GNSS outage start." if outage is not None else "", "", notes]
    md += ["", "## Figures", ""]
    for title, name in figures:
        md += [f"### {title}", "", f"![{title}]({name})", ""]
    report = out / "report.md"
    try:
        report.write_text("\n".join(md), encoding="utf-8")
    except OSError as exc:
        raise VizError(f"{report}: {exc.strerror or exc}") from None
    written.append(report)
    return written
