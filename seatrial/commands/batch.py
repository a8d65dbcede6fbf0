"""``seatrial batch``: many replays at once (datasets and simulated seeds times presets times a parameter grid).

    seatrial batch [DATASET|GLOB ...] [--scenario S --seeds 1-200 [--duration S]] [--preset P[,P...]]
                   [--set METHOD.KEY=V1,V2 ...] [--method both] [--cluster local:N | --scheduler tcp://H:P]
                   [--workers N] -o DIR [--force] [--quiet]

Each (input, preset, parameter combination) is one task; a worker reads its
dataset itself (or simulates the seed in memory), replays it and returns the
replay JSON's metrics. ``DIR/results.parquet`` has a row per task (inputs,
parameters, every metric, runtime, seatrial version, the error line of a
failed task), ``DIR/summary.md`` the median/p90/worst per parameter value,
``DIR/errors.png`` the error distributions. A rerun into the same DIR skips
the tasks already there (same content, parameters and version); ``--force``
reruns them. A failed task never stops the batch: its line is printed at the
end (each distinct line once) and the exit status is 1.
"""

from __future__ import annotations

import sys

NAME = "batch"
ORDER = 36
HELP = "replay many datasets/seeds times presets times a parameter grid, on a process pool or Dask"
DESCRIPTION = (
    "Each (input, preset, parameter combination) is one task, run on a local process pool (default: all cores), "
    "a Dask LocalCluster (--cluster local:N) or a running Dask cluster (--scheduler tcp://HOST:PORT). Results go "
    "to DIR/results.parquet (one row per task), DIR/summary.md and DIR/errors.png; a rerun skips the tasks done "
    "already (same dataset content, parameters and seatrial version) unless --force."
)


def add_arguments(parser) -> None:
    parser.add_argument("datasets", nargs="*", metavar="DATASET", help="dataset files or globs (quote the glob), each a trial; a "
                        "rotated set as one trial: its folder")
    parser.add_argument("--scenario", default=None, metavar="NAME|FILE.toml", help="simulate this scenario per seed")
    parser.add_argument("--seeds", default=None, metavar="SPEC", help="seeds of --scenario, e.g. 1-200 or 1,4,7-9")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulate only the first S seconds of each seed's trial")
    parser.add_argument("--sim-set", action="append", default=[], metavar="KEY=VALUE",
                        help="change one scenario parameter of the simulated trials (as simulate --set); repeatable")
    parser.add_argument("--preset", default="default", metavar="P[,P...]", help="presets (nav/presets; default: default)")
    parser.add_argument("--set", action="append", default=[], metavar="METHOD.KEY=V1[,V2...]",
                        help="a method parameter and its values to sweep (TOML values); repeatable: the grid is "
                             "the product")
    parser.add_argument("--method", default="both", metavar="NAME", help="method1, method2 or both (default both)")
    parser.add_argument("--outage-start", default=None, metavar="TIME",
                        help="as for replay (default: the trial's marked outage start)")
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="local pool processes (default all cores)")
    parser.add_argument("--cluster", default=None, metavar="local:N", help="start a Dask LocalCluster of N workers")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS", help="use a running Dask cluster")
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created)")
    parser.add_argument("--force", action="store_true", help="rerun the tasks already in DIR")
    parser.add_argument("--quiet", action="store_true", help="no progress bar")


def build_tasks(args) -> tuple[list[dict], dict, list[str]]:
    from batch.tasks import expand, expand_inputs, parse_grid
    from nav.accuracy import parse_seeds
    from nav.replay import method_names
    from seatrial.commands.accuracy import _presets
    from seatrial.commands.simulate import parse_sets

    paths = expand_inputs(args.datasets)
    sims = []
    if args.seeds and not args.scenario:
        raise ValueError("--seeds needs --scenario")
    if args.scenario:
        from sim import load_scenario

        sim_overrides = parse_sets(args.sim_set)
        load_scenario(args.scenario).with_overrides(sim_overrides)  # a bad scenario is refused before any work
        sims = [(args.scenario, s) for s in parse_seeds(args.seeds or "1")]
    else:
        sim_overrides = {}
        if args.sim_set or args.duration is not None:
            raise ValueError("--sim-set and --duration need --scenario")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    if not paths and not sims:
        raise ValueError("no input: give datasets or --scenario S --seeds SPEC")
    presets = _presets(args.preset)
    grid = parse_grid(args.set)
    methods = method_names(args.method)
    tasks = expand(paths, sims, presets, grid, methods, duration_s=args.duration, sim_overrides=sim_overrides,
                   outage_start=args.outage_start)
    _check_configs(tasks)
    return tasks, {"preset": presets, **grid}, methods


def _check_configs(tasks: list[dict]) -> None:
    """Every distinct config through the methods' own checks: a mistyped --set is refused before any work."""
    import json

    import nav.method1 as m1
    from batch.tasks import config_of
    from nav.method2 import Method2Config

    seen = set()
    for t in tasks:
        ident = json.dumps([t["preset"], t["params"]], sort_keys=True)
        if ident in seen:
            continue
        seen.add(ident)
        config = config_of(t)
        try:
            m1._config(config.get("method1", {}))
            Method2Config.from_dict(config.get("method2", {}))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"--set {t['params']} with preset {t['preset']}: {exc}") from None



def _run_engine(engine, tasks, out, force, show):
    from batch import run_batch

    with engine:
        if show:
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn,
                                       TimeRemainingColumn)

            with Progress(TextColumn("batch"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[failed]} failed"),
                          TimeElapsedColumn(), TextColumn("left"), TimeRemainingColumn(), transient=True) as bar:
                task = bar.add_task("batch", total=len(tasks), failed=0)
                failed = [0]

                def tick(row):
                    failed[0] += bool(row.get("error"))
                    bar.update(task, advance=1, failed=failed[0])

                return run_batch(tasks, out, engine, force=force, progress=tick)
        return run_batch(tasks, out, engine, force=force)


def run(args) -> int:
    from batch import BatchInterrupted, Engine
    from batch.output import FIGURE, SUMMARY, TABLE, write_figure, write_summary
    from seatrial.commands.accuracy import _check_output, _pyarrow

    tasks, swept, methods = build_tasks(args)
    out = _check_output(args.output)
    _pyarrow()  # refused before the work, not after
    engine = Engine(workers=args.workers, cluster=args.cluster, scheduler=args.scheduler)
    out.mkdir(exist_ok=True)
    show = not args.quiet and sys.stderr.isatty()
    try:
        rows, skipped = _run_engine(engine, tasks, out, args.force, show)
    except KeyboardInterrupt as stop:  # BatchInterrupted, or a Ctrl-C outside the task loop (starting, stopping)
        from batch.output import read_rows
        from seatrial.cli import EXIT_INTERRUPTED

        if not isinstance(stop, BatchInterrupted):
            inputs = {t["input"] for t in tasks}
            stop = BatchInterrupted(sum(1 for r in read_rows(out) if r.get("input") in inputs and not r.get("error")),
                                    len(tasks))
        print(f"seatrial: batch interrupted: {stop.done} of {stop.total} tasks done and kept in {out / TABLE}; "
              f"the same command resumes from there", file=sys.stderr)
        return EXIT_INTERRUPTED
    write_summary(out, rows, swept, methods, skipped=skipped)
    write_figure(out, rows, swept, methods)
    bad = [r for r in rows if r.get("error")]
    print(f"{len(rows)} tasks on {engine.kind} ({engine.workers} worker{'s' if engine.workers > 1 else ''}): "
          f"{len(rows) - len(bad)} done ({skipped} from an earlier run), {len(bad)} failed; "
          f"{out / TABLE}, {out / SUMMARY}, {out / FIGURE}")
    for line in dict.fromkeys(r["error"] for r in bad):  # each distinct line once (one bad file fails all its tasks)
        print(f"seatrial: {line}", file=sys.stderr)
    return 1 if bad else 0
