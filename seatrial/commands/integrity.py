"""``seatrial integrity trial.mcap [--json] [--write]``: where GNSS disagreed with the ship's own sensors.

Runs the GNSS integrity monitor (:mod:`nav.integrity`) over a recorded
trial, every message through the same causal step the live navigation uses:
GNSS position, velocity and time against the DVL and gyrocompass dead
reckoning, and the signs of jamming. Prints each alarm (kind, where its
evidence began, when it was found, the numbers) and where GNSS agreed
again; ``--json`` gives ``{"alarms": [{"kind", "start_ns", "detected_ns",
"evidence"}], "agreements": [...], "false_alarms", "detection_delay_s"}``,
the last two when the trial carries the truth of a simulated attack.
``--write`` stores them as annotations (author ``seatrial integrity``),
replacing those of an earlier ``--write``.
"""

from __future__ import annotations

NAME = "integrity"
ORDER = 37
HELP = "check GNSS against the DVL and gyrocompass dead reckoning: spoofing, jamming, time jumps"
DESCRIPTION = (
    "Run the GNSS integrity monitor over a trial: GNSS position, velocity and time against the ship's own "
    "dead reckoning (DVL bottom track, gyrocompass, IMU rates), and fix loss, satellites, HDOP and GST sd "
    "for jamming. Each alarm gives its kind, where its evidence began (where navigation should stop using "
    "GNSS: `seatrial replay --integrity`), when it was found and its numbers; and where GNSS agrees again."
)

AUTHOR = "seatrial integrity"


def add_arguments(parser) -> None:
    parser.add_argument("path", nargs="+", help="the trial (MCAP), or a rotated set as one trial (--write needs one file)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the lines")
    parser.add_argument("--write", action="store_true",
                        help="store the alarms and the agreements as annotations in the dataset")


def annotations_of(result, now_ns: int, taken: set) -> list:
    """The alarms (start to detection) and agreements as annotations, labelled as nav.integrity.offline says."""
    from nav.integrity.offline import AGREE_LABEL, ALARM_LABEL
    from schemas import annotations as A

    out = []
    for a in result.alarms:
        ann = A.Annotation(start_ns=a.start_ns, end_ns=max(a.start_ns, a.detected_ns), label=ALARM_LABEL,
                           text=f"GNSS integrity alarm ({a.kind}): {describe(a)}", author=AUTHOR, created_ns=now_ns,
                           tags=["integrity", a.kind] + [f"{k}={_short(v)}" for k, v in a.evidence.items()])
        ann.id = A.new_id(ann, taken)
        taken.add(ann.id)
        out.append(ann)
    for g in result.agreements:
        ann = A.Annotation(start_ns=g.since_ns, end_ns=g.t_ns, label=AGREE_LABEL,
                           text=f"GNSS agrees again with the dead reckoning (after the {g.evidence.get('after')} alarm)",
                           author=AUTHOR, created_ns=now_ns, tags=["integrity", "agree"])
        ann.id = A.new_id(ann, taken)
        taken.add(ann.id)
        out.append(ann)
    return out


def _short(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def describe(a) -> str:
    """One line of an alarm's evidence, for a person."""
    e = a.evidence
    if a.kind == "position":
        return f"the fix jumped {e['jump_m']:.1f} m against the dead reckoning (chi2 {e['chi2']:.0f} > {e['threshold']:.1f})"
    if a.kind == "drift":
        return (f"GNSS moves {e['block_innovation_n_mps']:+.2f} m/s north, {e['block_innovation_e_mps']:+.2f} m/s east "
                f"off the dead reckoning (CUSUM {e['cusum']:.1f} > {e['threshold']:.1f})")
    if a.kind == "velocity":
        return (f"GNSS velocity {e['innovation_n_mps']:+.2f} m/s north, {e['innovation_e_mps']:+.2f} m/s east off "
                f"the dead reckoning (chi2 {e['chi2']:.0f} > {e['threshold']:.1f})")
    if a.kind == "time":
        return (f"the GNSS time jumped {e['offset_change_s']:+.3f} s against the receive clock "
                f"(beyond {e['threshold_s']:.3f} s for {e['fixes']} fixes)")
    cn0 = f", C/N0 mean {e['cn0_mean_dbhz']:.1f} dB-Hz" if isinstance(e.get("cn0_mean_dbhz"), float) else ""
    began = [k[len("onset_"):-len("_ns")].replace("cn0_mean", "C/N0").replace("hdop", "HDOP")
             for k, v in e.items() if k.startswith("onset_") and v == a.start_ns]
    return (f"{', '.join(e.get('signs', []))}: {e['mean_signs']:.1f} signs per fix over the window "
            f"(>= {e['threshold']:.1f}); satellites {e.get('satellites')}, HDOP {e.get('hdop')}{cn0}"
            + (f"; degrading from the {' and '.join(began)} trend's change point" if began else ""))


def run(args) -> int:
    import json
    import sys
    import time

    from nav.integrity import run as run_monitor
    from schemas import annotations as A
    from schemas.dataset_set import refuse_set, single

    path = args.path = single(args.path)
    if args.write:
        refuse_set(path, "integrity --write")
    result = run_monitor(path)
    summary = result.summary()
    summary["dataset"] = str(path)
    if args.write:
        old = [a for a in A.read_annotations(path) if a.author != AUTHOR]
        new = annotations_of(result, time.time_ns(), {A.effective_id(a) for a in old})
        A.write_annotations(path, old + new)
        summary["annotations_written"] = len(new)
    if args.json:
        print(json.dumps(summary, indent=2, allow_nan=False, default=_json_default))
    else:
        t0 = result.start_ns
        rel = lambda t: f"+{(t - t0) / 1e9:.1f} s"  # noqa: E731
        for a in result.alarms:
            print(f"{rel(a.detected_ns):>10}  ALARM {a.kind:9s} evidence from {rel(a.start_ns)} ({A.utc(a.start_ns)}): "
                  f"{describe(a)}")
        for g in result.agreements:
            print(f"{rel(g.t_ns):>10}  GNSS agrees again (since {rel(g.since_ns)}, after the {g.evidence.get('after')} alarm)")
        if "detection_delay_s" in summary:
            d = summary["detection_delay_s"]
            print(f"attack ({summary['attack'].get('kind')}) at {rel(summary['attack']['start_ns'])}: "
                  + ("not detected" if d is None else f"detected after {d:.1f} s") + f", {summary['false_alarms']} false alarms")
    n = len(result.alarms)
    what = (f"{n} alarm{'s' if n != 1 else ''} ({', '.join(a.kind for a in result.alarms)})" if n
            else "no alarm: GNSS agrees with the dead reckoning throughout")
    print(f"{path}: {what}" + (": written as annotations" if args.write else ""), file=sys.stderr)
    return 0


def _json_default(x):
    if hasattr(x, "item"):
        return x.item()
    if hasattr(x, "tolist"):
        return x.tolist()
    raise TypeError(type(x).__name__)
