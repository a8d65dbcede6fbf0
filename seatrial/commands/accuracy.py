"""``seatrial accuracy``: simulate and replay many seeds, and give the error distribution per preset and method.

    seatrial accuracy [--scenario S] [--seeds 1-20] [--preset paper,default,aided] [--json] [-o DIR]

Every seed's trial is simulated in memory and replayed with both methods
under each preset (``nav/presets/*.toml``); the table gives, per preset and
method, the median, 90th percentile and worst over seeds of the max, final
and 95th-percentile horizontal error and of the max heading error, beside
the paper's figures. ``--json`` prints one object (:func:`nav.accuracy.summarize`);
``-o DIR`` also writes ``DIR/accuracy.parquet`` (one row per seed, preset and
method), ``DIR/accuracy.json`` and ``DIR/accuracy.png`` (the distribution over
seeds). Seeds run in parallel on the batch engine (``--workers``, default all cores;
``--cluster local:N`` or ``--scheduler ADDRESS`` for Dask, as ``seatrial batch``); the numbers
do not depend on the worker count.
"""

from __future__ import annotations

import json
import os

NAME = "accuracy"
ORDER = 35
HELP = "simulate and replay many seeds: the error distribution per preset and method, beside the paper's"
DESCRIPTION = (
    "Simulate a scenario for each seed, replay it through both methods under each preset (paper: as the paper "
    "ran them; default: our best unaided configuration; aided: with the gyrocompass heading aid), and print the "
    "median, 90th percentile and worst over seeds of the max, final and p95 horizontal error and of the max "
    "heading error, beside the paper's figures."
)

#: (row key, label, unit, statistics shown)
TABLE = (
    ("max_horizontal_error_m", "max horizontal error", "m", ("median", "p90", "worst")),
    ("final_horizontal_error_m", "final horizontal error", "m", ("median", "p90", "worst")),
    ("p95_horizontal_error_m", "p95 horizontal error", "m", ("median", "p90", "worst")),
    ("max_heading_error_deg", "max heading error", "deg", ("median", "p90", "worst")),
    ("max_heading_course_difference_deg", "max heading - true course (paper Fig. 8)", "deg", ("median", "p90", "worst")),
    ("speed_error_sd_mps", "speed error sd", "m/s", ("median", "p90", "worst")),
    ("dvl_speed_error_sd_mps", "DVL alone: speed error sd", "m/s", ("median", "p90", "worst")),
    ("max_roll_fog_difference_deg", "max roll difference to the FOG", "deg", ("median", "p90", "worst")),
    ("max_pitch_fog_difference_deg", "max pitch difference to the FOG", "deg", ("median", "p90", "worst")),
)


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", default="tokyo-bay", metavar="NAME|FILE.toml",
                        help="tokyo-bay (default, the paper's conditions), tokyo-bay-clean, or a scenario TOML file")
    parser.add_argument("--seeds", default="1-20", metavar="SPEC", help="seeds, e.g. 1-20 or 1,4,7-9 (default 1-20)")
    parser.add_argument("--preset", default="paper,default,aided", metavar="P[,P...]",
                        help="presets to replay with (nav/presets: paper, default, aided; default all three)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("-o", "--output", metavar="DIR", default=None,
                        help="also write DIR/accuracy.parquet (per seed), accuracy.json and accuracy.png")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="worker processes (default: all cores); the numbers do not depend on it")
    parser.add_argument("--cluster", default=None, metavar="local:N",
                        help="run the seeds on a Dask LocalCluster of N workers (as seatrial batch)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run the seeds on a running Dask cluster (as seatrial batch)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulate only the first S seconds of each trial (default: the whole scenario)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="change one scenario parameter, as for `seatrial simulate --set`; repeatable")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def _presets(spec: str) -> list[str]:
    from nav.presets import PresetError, preset_names

    names = [p.strip() for p in spec.split(",") if p.strip()]
    if not names:
        raise ValueError("--preset: give at least one preset")
    for p in names:
        if p not in preset_names():
            raise PresetError(f"--preset: unknown preset {p!r} (known: {', '.join(preset_names())})")
    return list(dict.fromkeys(names))


def _check_output(path: str):
    import pathlib

    out = pathlib.Path(path)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: is a file, not a folder")
    if not out.exists() and not out.parent.is_dir():
        raise ValueError(f"{out}: folder {out.parent} does not exist")
    return out


def run(args) -> int:
    import sys

    from nav.accuracy import parse_seeds, summarize
    from seatrial.commands.simulate import parse_sets
    from sim import load_scenario

    seeds = parse_seeds(args.seeds)
    presets = _presets(args.preset)
    overrides = parse_sets(args.set)
    load_scenario(args.scenario).with_overrides(overrides)  # a bad scenario is refused before any work
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    workers = args.workers if args.workers is not None else (os.cpu_count() or 1)
    if workers < 1:
        raise ValueError(f"--workers must be at least 1, got {workers}")
    from batch.engine import Engine

    # the batch room's engine: a local pool (or this process for one worker or one seed), or Dask
    engine = Engine(workers=min(workers, len(seeds)), cluster=args.cluster, scheduler=args.scheduler)
    out = _check_output(args.output) if args.output else None
    if out is not None:
        _pyarrow()  # refused before the work, not after

    show = not args.quiet and sys.stderr.isatty()
    with engine:
        rows = _run(args, seeds, presets, overrides, engine, show)
    summary = summarize(rows)
    if out is not None:
        out.mkdir(exist_ok=True)
        _write_parquet(rows, out / "accuracy.parquet")
        (out / "accuracy.json").write_text(json.dumps(summary, indent=2) + "\n")
        _write_figure(rows, presets, out / "accuracy.png", args.scenario)
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False))
    else:
        _print_table(rows, presets, args.scenario, seeds)
        if out is not None:
            print(f"per seed: {out / 'accuracy.parquet'}   figure: {out / 'accuracy.png'}")
    return 0


def _run(args, seeds, presets, overrides, engine, show: bool) -> list[dict]:
    from nav.accuracy import run_seeds

    kw = dict(duration_s=args.duration, overrides=overrides or None, imap=engine.imap_unordered)
    if not show:
        return run_seeds(args.scenario, seeds, presets, **kw)
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    with Progress(TextColumn("seeds"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), TextColumn("left"),
                  TimeRemainingColumn(), transient=True) as bar:
        task = bar.add_task("seeds", total=len(seeds))
        return run_seeds(args.scenario, seeds, presets, progress=lambda s: bar.advance(task), **kw)


def _pyarrow():
    from schemas.tabular import _pyarrow as load

    return load()


def _write_parquet(rows: list[dict], path) -> None:
    from nav.accuracy import ROW_METRICS

    pa, pq = _pyarrow()
    columns = {"seed": pa.array([r["seed"] for r in rows], pa.int64()),
               "preset": pa.array([r["preset"] for r in rows], pa.string()),
               "method": pa.array([r["method"] for r in rows], pa.string())}
    for key in ROW_METRICS:
        columns[key] = pa.array([r[key] for r in rows], pa.float64())
    pq.write_table(pa.table(columns), str(path))


def _write_figure(rows: list[dict], presets: list[str], path, scenario: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from nav.accuracy import METHOD_NAMES, PAPER

    panels = (("max_horizontal_error_m", "max horizontal error (m)"), ("max_heading_error_deg", "max heading error (deg)"),
              ("max_heading_course_difference_deg", "max heading - true course (deg, paper Fig. 8)"))
    fig, axes = plt.subplots(1, len(panels), figsize=(15, 4.8))
    labels = [f"{p}\n{m.replace('method', 'Method ')}" for p in presets for m in METHOD_NAMES]
    for ax, (key, title) in zip(axes, panels):
        data = [np.array([r[key] for r in rows if r["preset"] == p and r["method"] == m and r[key] is not None])
                for p in presets for m in METHOD_NAMES]
        pos = np.arange(1, len(data) + 1)
        ax.boxplot([d if len(d) else [np.nan] for d in data], positions=pos, widths=0.5, showfliers=False)
        rng = np.random.default_rng(0)  # jitter of the dots only
        for x, d in zip(pos, data):
            ax.plot(x + rng.uniform(-0.12, 0.12, len(d)), d, "o", ms=3, alpha=0.6, color="tab:blue")
        for i, m in enumerate(METHOD_NAMES):
            v = PAPER[m].get(key)
            if v is not None:
                xs = [j * len(METHOD_NAMES) + i + 1 for j in range(len(presets))]
                ax.plot(xs, [v] * len(xs), "_", ms=28, mew=2.5, color="tab:red",
                        label="the paper" if i == 0 else None)
        ax.set_xticks(pos, labels, fontsize=8)
        ax.set_title(title, fontsize=10)
        ax.grid(axis="y", alpha=0.3)
        ax.set_ylim(bottom=0)
    axes[0].legend(loc="upper right", fontsize=8)
    n = len({r["seed"] for r in rows})
    fig.suptitle(f"{scenario}: error over {n} seeds (box: quartiles, whiskers 1.5 IQR; dots: seeds; red: the paper)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _fmt(v, unit: str) -> str:
    if v is None:
        return "-"
    return f"{v:.3f}" if unit == "m/s" else f"{v:.2f}" if unit == "deg" else f"{v:.0f}"


def _print_table(rows: list[dict], presets: list[str], scenario: str, seeds: list[int]) -> None:
    from rich.console import Console
    from rich.table import Table

    from nav.accuracy import METHOD_NAMES, PAPER, statistics

    console = Console()
    if not console.is_terminal:
        console = Console(width=160)
    span = f"seeds {seeds[0]}-{seeds[-1]}" if seeds == list(range(seeds[0], seeds[-1] + 1)) else f"seeds {seeds}"
    for method in METHOD_NAMES:
        table = Table(title=f"{scenario}, {span} ({len(seeds)}): {method.replace('method', 'Method ')}")
        table.add_column("")
        table.add_column("unit")
        for p in presets:
            table.add_column(f"{p}\nmedian", justify="right")
            table.add_column(f"{p}\np90", justify="right")
            table.add_column(f"{p}\nworst", justify="right")
        table.add_column("paper", justify="right", style="dim")
        for key, label, unit, _ in TABLE:
            cells = []
            for p in presets:
                cells.extend(_fmt(v, unit) for v in statistics(rows, p, method, key))
            if all(c == "-" for c in cells):
                continue
            table.add_row(label, unit, *cells, _fmt(PAPER[method].get(key), unit))
        console.print(table)
