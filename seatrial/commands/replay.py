"""``seatrial replay``: run a trial through the navigation methods with GNSS cut off, and report.

    seatrial replay trial.mcap --method 1|2|both [--preset NAME] [--json] [--outage-start X | --integrity] [--rrd out.rrd]

Without ``--json`` a table like the paper's section 4.2; with it, one JSON
object (see :mod:`nav.replay` for its keys). ``--rrd`` writes a Rerun
recording through ``viz.recording.write_rrd``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from seatrial.replay_options import add_replay_options, method_configs
from seatrial.commands._files import add_overwrite, refuse_file

NAME = "replay"
ORDER = 30
HELP = "replay a trial through Method 1 / Method 2 with GNSS cut at the outage start"
DESCRIPTION = (
    "Replay a recorded or simulated trial through the paper's navigation methods. GNSS is used up to the "
    "outage start (the trial's marked start, or --outage-start) and never after it; the result is compared "
    "with the reference (truth for simulated trials, else RTK GNSS) from then on."
)

#: the paper's figures (section 4.2), for the table
PAPER = {
    "method1": {"max_horizontal_error_m": 943.0, "speed_error_sd_mps": 0.09, "dvl_speed_error_sd_mps": 0.11},
    "method2": {"max_horizontal_error_m": 579.0},
}


def _annotate(path, traces) -> int:
    """The methods' events as annotations in the trial (schemas/annotations.py); how many were written."""
    import time

    from schemas import annotations as A

    authors = {f"seatrial replay {name}" for name in traces}
    keep = [a for a in A.read_annotations(path) if a.author not in authors]
    taken = {A.effective_id(a) for a in keep}
    now = time.time_ns()
    new = []
    for name, tr in traces.items():
        for e in tr.events:
            a = A.Annotation(start_ns=int(e.t_ns), end_ns=int(e.t_ns), label=e.kind, text=e.text,
                             author=f"seatrial replay {name}", created_ns=now, tags=["replay", name, e.level])
            a.id = A.new_id(a, taken)
            taken.add(a.id)
            new.append(a)
    A.write_annotations(path, keep + new)
    return len(new)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", nargs="+", help="the trial (MCAP), or a rotated set as one trial: its files, a glob "
                                                "or its folder (schemas/dataset_set.py)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("--rrd", metavar="PATH", default=None, help="also write a Rerun recording of every intermediate")
    add_replay_options(parser, default_method="1")
    add_overwrite(parser, what="an existing --rrd recording")
    parser.add_argument("--integrity", action="store_true",
                        help="run the GNSS integrity monitor first (seatrial integrity) and start the outage where its "
                             "first alarm's evidence began (with no alarm: at the marked outage start, said on stderr)")
    parser.add_argument("--annotate", action="store_true",
                        help="store the methods' events (DVL rejected, bottom lock, DZUPT windows, ...) in the trial as "
                             "annotations (author 'seatrial replay <method>', replacing an earlier --annotate's)")


def run(args) -> int:
    from nav.replay import method_names, replay
    from schemas.dataset_set import refuse_set, single

    args.path = single(args.path)
    if args.annotate:
        refuse_set(args.path, "replay --annotate")
    names = method_names(args.method)
    config = method_configs(args, names)
    if args.rrd:
        _check_rrd_path(args.rrd)
        refuse_file(args.rrd, args.overwrite)
    source, outage_start, integrity = args.path, args.outage_start, None
    if args.integrity:
        source, outage_start, integrity = integrity_outage(args.path, args.outage_start)
    # streamed (flat memory), --rrd too: the recording draws the non-IMU streams and the traces, which the block
    # replay gives (on disk past a bounded memory, nav.spill), not the IMU's raw samples
    trial, traces, summary = replay(source, names, outage_start=outage_start, config=config, stream=True)
    if integrity is not None:
        summary["integrity"] = integrity
    say_mounting(trial)
    say_warnings(traces)
    if args.rrd:
        summary["rrd_bytes"] = _write_rrd(trial, traces, summary, args.rrd)
        summary["rrd"] = str(args.rrd)
    if args.annotate:
        summary["annotations_written"] = _annotate(args.path, traces)
    if args.json:
        print(json.dumps(_jsonable(summary), indent=2, allow_nan=False))
    else:
        _print_table(summary)
        if args.rrd:
            size = summary.get("rrd_bytes")
            print(f"recording: {args.rrd}{'' if size is None else f', {size / 1e6:.1f} MB'}   "
                  f"(open it: rerun {args.rrd}  or  seatrial view {args.rrd})")
    return 0


def integrity_outage(path, outage_start):
    """(trial, outage start for replay(), the integrity summary) from the monitor's first alarm.

    The outage starts where the first alarm's evidence began (1 us before,
    so that the fix that gave it is cut too, whatever the float rounding of
    seconds); with no alarm, at the trial's marked outage start (said on
    stderr), else a ReplayError.
    """
    import sys

    from nav.dataset import load
    from nav.integrity import run as run_monitor
    from nav.replay import ReplayError

    if outage_start is not None:
        raise ReplayError("--integrity sets the outage start from the monitor's first alarm: give it or --outage-start, not both")
    trial = load(path)
    result = run_monitor(trial)
    first = result.first_start_ns
    info = result.summary()
    if first is None:
        if trial.outage_start_ns is None:
            raise ReplayError(f"{path}: the integrity monitor found no alarm (GNSS agrees throughout) and no outage is "
                              "marked: give --outage-start")
        print(f"seatrial: {path}: the integrity monitor found no alarm: the outage starts at the marked start",
              file=sys.stderr)
        return trial, None, info
    a = result.alarms[0]
    print(f"seatrial: {path}: GNSS integrity alarm ({a.kind}): the outage starts at "
          f"+{(first - trial.start_ns) / 1e9:.1f} s, where its evidence began", file=sys.stderr)
    info["outage_from_alarm"] = a.as_dict()
    return trial, (first - 1000 - trial.start_ns) / 1e9, info


def say_mounting(trial) -> None:
    """Warn once when the dataset gives no GNSS antenna or DVL mounting, saying what is assumed (nav.mounting).

    A mounting given as zeros is a mounting (used as given, no warning); an
    absent one is taken as :data:`nav.mounting.DEFAULT_*` by both methods.
    """
    import sys

    from nav.mounting import missing, missing_warning

    text = missing_warning(missing(trial, ("gnss", "dvl")))
    if text:
        print(f"warning: {text}", file=sys.stderr)


def say_warnings(traces: dict) -> None:
    """A method's warnings (no gated minute, no slip scaling, bottom lock lost, ...) on stderr, one line per kind.

    They change how far the result can be trusted, so a person sees them
    beside the table, not only in the recording. A kind that recurs (bottom
    lock lost at each ping) is given once, with its count.
    """
    import sys

    for name, trace in traces.items():
        seen: dict[str, list] = {}
        for ev in getattr(trace, "events", ()):
            if ev.level in ("warning", "error"):
                seen.setdefault(ev.kind, []).append(ev)
        for evs in seen.values():
            more = f" (the first of {len(evs)})" if len(evs) > 1 else ""
            print(f"warning: {name}: {evs[0].text}{more}", file=sys.stderr)


def _check_rrd_path(path) -> None:
    """Refuse an --rrd that cannot be written before the replay is run, not after."""
    try:
        from viz.recording import check_rrd_path
    except ImportError:
        return  # _write_rrd says what is missing
    check_rrd_path(path)


def _write_rrd(trial, traces, summary, path) -> int:
    """The recording written; its size in bytes."""
    from nav.replay import ReplayError

    try:
        from viz import recording
    except ModuleNotFoundError as exc:
        if exc.name in ("viz.recording", "viz"):
            raise ReplayError("--rrd: the Rerun recording is not available in this version of seatrial "
                              "(viz.recording is missing)") from None
        raise
    if not hasattr(recording, "write_rrd"):
        raise ReplayError("--rrd: viz.recording has no write_rrd in this version of seatrial")
    size = recording.write_rrd(trial, traces, summary, path, outage_start_ns=summary["outage_start_ns"])
    return int(size) if size is not None else Path(path).stat().st_size


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if hasattr(x, "item") and not isinstance(x, (str, bytes)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


ROWS = [
    ("outage_s", "GNSS outage", "s", "{:.0f}"),
    ("final_horizontal_error_m", "final horizontal error", "m", "{:.1f}"),
    ("max_horizontal_error_m", "max horizontal error", "m", "{:.1f}"),
    ("p95_horizontal_error_m", "95th pct horizontal error", "m", "{:.1f}"),
    ("final_north_error_m", "final north error", "m", "{:+.1f}"),
    ("final_east_error_m", "final east error", "m", "{:+.1f}"),
    ("baseline_final_horizontal_error_m", "gyro + DVL alone: final error", "m", "{:.1f}"),
    ("max_heading_error_deg", "max heading error", "deg", "{:.2f}"),
    ("speed_error_sd_mps", "speed error sd", "m/s", "{:.3f}"),
    ("speed_error_max_mps", "speed error max", "m/s", "{:.3f}"),
    ("dvl_speed_error_sd_mps", "DVL alone: speed error sd", "m/s", "{:.3f}"),
    ("max_roll_error_deg", "max roll error", "deg", "{:.2f}"),
    ("max_pitch_error_deg", "max pitch error", "deg", "{:.2f}"),
    ("dzupt_updates", "DZUPT bias updates", "", "{:d}"),
    ("initial_bias_deg_s", "yaw-rate bias at the outage", "deg/s", "{:+.4f}"),
    ("dvl_rejected", "DVL pings rejected", "", "{:d}"),
    ("nis_alarms", "innovation windows over bound", "", "{:d}"),
    ("imu_noise_used", "IMU noise model", "", "{}"),
    ("nees_nav_mean_outage", "mean NEES, navigation, outage (9 states)", "", "{:.1f}"),
    ("nees_mean", "mean NEES with the IMU biases (15 states)", "", "{:.1f}"),
    ("runtime_s", "runtime after loading", "s", "{:.3f}"),
    ("compile_s", "machine code compile/load (apart)", "s", "{:.3f}"),
]


def _fmt(fmt: str, v) -> str:
    if v is None:
        return "-"
    try:
        return fmt.format(v)
    except (ValueError, TypeError):
        return str(v)


def _print_table(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    methods = summary["methods"]
    table = Table(title=f"{summary['dataset']}: {summary['outage_s'] / 60:.0f} min without GNSS, "
                        f"reference {summary['reference']}")
    table.add_column("")
    table.add_column("unit")
    for name in methods:
        table.add_column(name, justify="right")
        if any(k in PAPER.get(name, {}) for k, *_ in ROWS):
            table.add_column(f"{name} (paper)", justify="right", style="dim")
    for key, label, unit, fmt in ROWS:
        if all(methods[n].get(key) is None for n in methods):
            continue
        row = [label, unit]
        for name in methods:
            row.append(_fmt(fmt, methods[name].get(key)))
            if any(k in PAPER.get(name, {}) for k, *_ in ROWS):
                row.append(_fmt(fmt, PAPER[name].get(key)))
        table.add_row(*row)
    console = Console()
    if not console.is_terminal:  # piped or redirected: rich would wrap the table at 80 columns
        console = Console(width=160)
    console.print(table)
