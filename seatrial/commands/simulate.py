"""``seatrial simulate``: write a virtual sea trial (MCAP) from a scenario."""

from __future__ import annotations

from seatrial.commands._files import add_overwrite, refuse_file

NAME = "simulate"
HELP = "simulate a sea trial (IMU, DVL, GNSS, gyrocompass, FOG, truth) into an MCAP dataset"
ORDER = 10
DESCRIPTION = (
    "Simulate a sea trial and write it as a seatrial dataset. Scenarios: tokyo-bay (the paper's "
    "70-minute trial off Haneda under the paper's conditions, GNSS outage marked after 10 minutes), "
    "tokyo-bay-clean (the same trial with an easier IMU and a clean DVL) and static (the IMU at rest "
    "for hours, for Allan variance), or your own TOML file (copy sim/scenarios/tokyo-bay-clean.toml, "
    "which documents every key). "
    "The same seed gives the same trial."
)


def add_arguments(parser) -> None:
    parser.add_argument("--scenario", default="tokyo-bay", metavar="NAME|FILE.toml",
                        help="tokyo-bay (default), tokyo-bay-clean, static, or a scenario TOML file")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="simulate only the first S seconds (default: the whole scenario)")
    parser.add_argument("--ideal", action="store_true", help="noise-free, bias-free sensors (for analytic checks)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="change one scenario parameter, VALUE in TOML syntax "
                             "(e.g. --set dvl.noise_mps=[0.05,0.05,0.02] --set route.speed_kn=8); repeatable")
    parser.add_argument("-o", "--output", metavar="trial.mcap", help="the dataset to write")
    parser.add_argument("--rotate-duration", type=float, default=0.0, metavar="S",
                        help="write the trial as a rotated set, a new file every S seconds of data (rounded up to "
                             "whole minutes), named as the recorder names them: trial-000.mcap, trial-001.mcap, ...")
    add_overwrite(parser, what="an existing dataset (with --rotate-duration: the set's files, and any later "
                               "file of an earlier, longer set of that name)")
    parser.add_argument("--print-scenario", action="store_true",
                        help="print the scenario's TOML (overrides applied) instead of simulating, to copy and change")
    parser.add_argument("--quiet", action="store_true", help="no progress bar or summary")


def run(args) -> int:
    import os
    import pathlib
    import sys

    from sim import simulate, write_trial

    if args.print_scenario:
        from sim import load_scenario

        sys.stdout.write(load_scenario(args.scenario).with_overrides(parse_sets(args.set)).text)
        return 0
    if not args.output:
        raise ValueError("give the dataset to write with -o trial.mcap (or --print-scenario)")
    if args.seed is not None and args.seed < 0:
        raise ValueError(f"--seed must not be negative, got {args.seed}")
    if args.duration is not None and not args.duration > 0:
        raise ValueError(f"--duration must be positive, got {args.duration}")
    out = pathlib.Path(args.output)
    if out.is_dir():
        raise ValueError(f"{out}: is a directory; give a file name like trial.mcap")
    parent = out.parent if str(out.parent) else pathlib.Path(".")
    if parent.exists() and not parent.is_dir():
        raise ValueError(f"{out}: {parent} is a file, not a folder")
    if not parent.is_dir():
        raise ValueError(f"{out}: folder {parent} does not exist")
    from sim import load_scenario

    load_scenario(args.scenario).with_overrides(parse_sets(args.set))  # a bad scenario or --set first, then the output
    if args.rotate_duration < 0 or args.rotate_duration != args.rotate_duration:
        raise ValueError(f"--rotate-duration must be positive, got {args.rotate_duration}")
    if args.rotate_duration:
        return _run_rotated(args, out)
    refuse_file(out, args.overwrite)
    tmp = out.with_name(out.name + ".part")
    overrides = parse_sets(args.set)

    def work(sim_cb, write_cb):
        result = simulate(args.scenario, args.seed, args.duration, ideal=args.ideal, overrides=overrides,
                          progress=sim_cb)
        try:
            counts = write_trial(result, tmp, progress=write_cb)
            os.replace(tmp, out)
        except OSError as exc:  # full disk, no permission: one line naming the file
            tmp.unlink(missing_ok=True)
            raise OSError(exc.errno, exc.strerror or str(exc), str(out)) from None
        except BaseException:
            tmp.unlink(missing_ok=True)
            raise
        return result, counts

    if args.quiet or not sys.stderr.isatty():
        result, counts = work(None, None)
    else:
        from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

        with Progress(TextColumn("{task.description:<28}"), BarColumn(), TextColumn("{task.percentage:>3.0f}%"),
                      TimeElapsedColumn(), transient=True) as bar:
            task_sim = bar.add_task("simulating", total=1.0)
            task_write = bar.add_task("writing", total=1.0)

            def sim_cb(stage, frac):
                bar.update(task_sim, completed=frac, description=f"simulating: {stage}")

            def write_cb(stage, frac):
                bar.update(task_write, completed=frac, description=stage)

            result, counts = work(sim_cb, write_cb)
    if not args.quiet:
        print(summary(result, counts, out))
    return 0


def _run_rotated(args, out) -> int:
    """The trial as a set: each file written as ``<name>.part``, all renamed once every one is complete."""
    import os
    import pathlib

    from recorder.output import rotated_name
    from sim import simulate, write_trial_set

    refuse_file(rotated_name(out, 0), args.overwrite)
    result = simulate(args.scenario, args.seed, args.duration, ideal=args.ideal, overrides=parse_sets(args.set))
    parts: list[str] = []
    try:
        parts, counts = write_trial_set(result, lambda k: rotated_name(out, k) + ".part", args.rotate_duration)
        finals = [p[:-len(".part")] for p in parts]
        for f in finals:
            refuse_file(f, args.overwrite)
        for p, f in zip(parts, finals):
            os.replace(p, f)
    except OSError as exc:
        for p in parts:
            pathlib.Path(p).unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror or str(exc), str(out)) from None
    except BaseException:
        for p in parts:
            pathlib.Path(p).unlink(missing_ok=True)
        raise
    k = len(finals)
    while args.overwrite and pathlib.Path(rotated_name(out, k)).exists():  # an earlier, longer set's tail
        pathlib.Path(rotated_name(out, k)).unlink()
        k += 1
    if not args.quiet:
        size = sum(os.path.getsize(f) for f in finals)
        print(f"wrote {len(finals)} files {finals[0]} .. {pathlib.Path(finals[-1]).name} ({size / 1e6:.1f} MB): "
              f"scenario {result.scenario.name}, seed {result.seed}, {result.duration_s / 60:.1f} min, "
              f"{sum(counts.values())} messages")
    return 0


def parse_sets(items: list[str], option: str = "--set", example: str = "route.speed_kn=8") -> dict:
    """``KEY=VALUE`` strings to overrides; VALUE is a TOML value (a bare word is taken as a string)."""
    import tomllib

    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ValueError(f"{option} {item!r}: expected KEY=VALUE, e.g. {option} {example}")
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        out[key] = value
    return out


def summary(result, counts: dict[str, int], path) -> str:
    """A short dataset summary for a person."""
    import datetime as dt
    import os

    start = dt.datetime.fromtimestamp(result.start_ns / 1e9, dt.timezone.utc)
    lines = [
        f"wrote {path} ({os.path.getsize(path) / 1e6:.1f} MB): scenario {result.scenario.name}, seed {result.seed}"
        + (", ideal sensors" if result.info.get("ideal") else ""),
        f"  start {start:%Y-%m-%d %H:%M:%S} UTC, {result.duration_s / 60:.1f} min"
        + (f", GNSS outage marked at +{(result.outage_start_ns - result.start_ns) / 1e9:.0f} s"
           if result.outage_start_ns is not None else ""),
    ]
    for topic in sorted(counts):
        n = counts[topic]
        rate = n / result.duration_s if result.duration_s > 0 else 0.0
        lines.append(f"  {topic:<24} {n:>8} messages" + (f"  {rate:7.2f} Hz" if topic != "/annotations" else ""))
    return "\n".join(lines)
