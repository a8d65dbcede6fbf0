"""``seatrial events trial.mcap [--write] [--json]``: events found in the data, with their evidence.

Bottom lock lost and regained, DVL jumps, GNSS fix quality drops and position
jumps, turns with their angle, device gaps (:mod:`nav.events`). ``--write``
stores them as annotations (author ``seatrial events``; the evidence as
``key=value`` tags), replacing the ones an earlier ``--write`` stored.
"""

from __future__ import annotations

NAME = "events"
HELP = "find events in the data (bottom lock lost, DVL jumps, GNSS drops and jumps, turns, gaps); --write annotates them"
ORDER = 36
DESCRIPTION = (
    "Find what happened in a trial from its data: DVL bottom lock lost and regained, DVL velocity "
    "jumps, GNSS fix quality drops and position jumps, turns with their angle, device gaps, recorder "
    "clock steps. Each "
    "event has its evidence. --write stores them as annotations (author 'seatrial events'), "
    "replacing those of an earlier --write; the dataset is rewritten atomically."
)

AUTHOR = "seatrial events"


def _clock(path) -> dict:
    import numpy as np

    from schemas.dataset import DatasetReader

    from schemas.dataset_set import DatasetSet, is_set

    paths = DatasetSet.open(path, say_gaps=False).paths if is_set(path) else [path]  # a set: each member's, in time order
    rows = [(m.time_ns or raw.log_time, m.reference_monotonic_ns, m.offset_ns, m.drift_ppb, m.source)
            for p in paths for _, m, raw in DatasetReader(p).decoded(["/recorder/clock"])]
    cols = list(zip(*rows)) if rows else [[], [], [], [], []]
    return {"t_ns": np.array(cols[0], np.int64), "reference_monotonic_ns": np.array(cols[1], np.int64),
            "offset_ns": np.array(cols[2], np.int64), "drift_ppb": np.array(cols[3], np.float64),
            "source": np.array(cols[4], object)}


def add_arguments(parser) -> None:
    parser.add_argument("dataset", nargs="+", help="the MCAP file, or a rotated set as one trial: its files, a glob or "
                                                   "its folder (--write needs one file)")
    parser.add_argument("--write", action="store_true", help="store the events as annotations in the dataset")
    parser.add_argument("--json", action="store_true", help="print the events as a JSON list")
    parser.add_argument("--gap-factor", type=float, default=5.0, metavar="K",
                        help="a device gap is longer than K median periods (default 5, as `info`)")


def run(args) -> int:
    import json
    import sys
    import time

    from nav.dataset import load
    from nav.events import find_events
    from schemas import annotations as A
    from seatrial.commands.info import build_report

    if not args.gap_factor > 1:
        raise ValueError("--gap-factor must be greater than 1")
    from schemas.dataset_set import refuse_set, single

    path = single(args.dataset)
    if args.write:
        refuse_set(path, "events --write")
    trial = load(path, ("dvl", "gnss_fix", "heading"))
    if not (trial.streams.get("heading") and len(trial.streams["heading"]) > 10):
        trial = load(path, ("dvl", "gnss_fix", "heading", "imu"))
    report = build_report(path, gap_factor=args.gap_factor)
    # device streams only (not the fix's Foxglove mirror, annotations, truth or solutions)
    gaps = {t: g for t, g in report["gaps"].items()
            if t != "/gnss/location" and not t.startswith(("/annotations", "/truth/", "/nav/"))}
    clock = _clock(path) if "/recorder/clock" in report["channels"] else None
    events = find_events(trial, gaps=gaps, clock=clock)
    if args.json:
        json.dump([{"label": e.label, "start_ns": e.start_ns, "end_ns": e.end_ns, "start_utc": A.utc(e.start_ns),
                    "end_utc": A.utc(e.end_ns), "text": e.text, "evidence": e.evidence} for e in events], sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        t0 = report["start_ns"] or 0
        for e in events:
            span = f"+{(e.start_ns - t0) / 1e9:8.1f} s" + (f" to +{(e.end_ns - t0) / 1e9:.1f} s" if e.end_ns > e.start_ns else "")
            print(f"{span:28s} {e.label:22s} {e.text}")
    counts: dict[str, int] = {}
    for e in events:
        counts[e.label] = counts.get(e.label, 0) + 1
    summary = ", ".join(f"{n} {k}" for k, n in sorted(counts.items())) or "no events"
    if args.write:
        old = [a for a in A.read_annotations(path) if a.author != AUTHOR]
        taken = {A.effective_id(a) for a in old}
        now = time.time_ns()
        new = []
        for e in events:
            a = A.Annotation(start_ns=e.start_ns, end_ns=e.end_ns, label=e.label, text=e.text, author=AUTHOR,
                             created_ns=now, tags=["event"] + [f"{k}={v}" for k, v in e.evidence.items()])
            a.id = A.new_id(a, taken)
            taken.add(a.id)
            new.append(a)
        A.write_annotations(path, old + new)
        print(f"{path}: {summary}: written as annotations", file=sys.stderr)
    else:
        print(f"{path}: {summary}", file=sys.stderr)
    return 0
