"""``seatrial cut trial.mcap --from T --to T [--drop-topics PATTERN] -o part.mcap``: share a span.

The messages whose time of validity (MCAP publish time) lies in [from, to],
without the topics that match ``--drop-topics`` (shell patterns, e.g.
``'/raw/*'`` to leave the raw device bytes out). The annotations that
overlap the span come along (whole), as do every metadata record (the
``seatrial.dataset`` record, the card) and attachment (the trial config); a
``seatrial.cut`` metadata record says where the part came from. Every kept
record is carried over unchanged (:mod:`schemas.rewrite`); the output is
written beside its final name and renamed when complete.
"""

from __future__ import annotations

NAME = "cut"
HELP = "write a time span of a dataset (optionally without some topics) to a new file"
ORDER = 34
DESCRIPTION = (
    "Write the part of a dataset between --from and --to (times as replay's --outage-start takes them: "
    "seconds from the trial start, 15min, or a UTC time), leaving out the topics that match "
    "--drop-topics (a shell pattern, repeatable or comma-separated, e.g. '/raw/*'). Annotations that "
    "overlap the span, metadata (dataset description, card) and attachments come along."
)

CUT_METADATA = "seatrial.cut"


def add_arguments(parser) -> None:
    parser.add_argument("dataset", nargs="+", help="the MCAP file, or a rotated set as one trial: its files, a glob or its "
                                                   "folder (merged into a temporary file beside the output first)")
    parser.add_argument("--from", dest="start", metavar="T", default=None, help="start of the span (default: the trial start)")
    parser.add_argument("--to", dest="end", metavar="T", default=None, help="end of the span (default: the trial end)")
    parser.add_argument("--drop-topics", action="append", default=[], metavar="PATTERN",
                        help="leave out topics matching this shell pattern (repeatable; comma-separated allowed)")
    parser.add_argument("-o", "--output", required=True, metavar="PART.mcap", help="the new file")
    parser.add_argument("--force", action="store_true", help="replace an existing output file")


def run(args) -> int:
    import os
    import sys

    from nav.replay import parse_time
    from schemas import annotations as A
    from schemas.dataset import DatasetError, DatasetReader
    from schemas.rewrite import rewrite, topics_matching

    from schemas.dataset_set import DatasetSet, is_set, one_file, single

    src, dst = single(args.dataset), args.output
    if is_set(src):  # the set as one file beside the output, cut, then let go
        if os.path.exists(dst) and not args.force:
            raise DatasetError(dst, "exists (use --force to replace it)")
        with one_file(src, dst) as merged:
            args.dataset, args.cut_source = merged, [os.path.basename(m) for m in DatasetSet.open(src, say_gaps=False).paths]
            return run(args)
    summary = DatasetReader(src).summary()
    data = [c for t, c in summary.channels.items() if not t.startswith("/annotations") and c.first_ns is not None]
    if not data:
        raise DatasetError(src, "has no messages to cut")
    t_start, t_end = min(c.first_ns for c in data), max(c.last_ns for c in data)
    lo = t_start if args.start is None else parse_time(args.start, t_start, "--from")
    hi = t_end if args.end is None else parse_time(args.end, t_start, "--to")
    if hi <= lo:
        raise ValueError(f"--to ({A.utc(hi)}) must be after --from ({A.utc(lo)})")
    if hi < t_start or lo > t_end:
        raise ValueError(f"{src}: {A.utc(lo)} to {A.utc(hi)} is outside the trial ({A.utc(t_start)} to {A.utc(t_end)})")
    if os.path.exists(dst):
        if os.path.exists(src) and os.path.samefile(src, dst):
            raise ValueError(f"{dst}: the output must not be the input")
        if not args.force:
            raise DatasetError(dst, "exists (use --force to replace it)")

    patterns = [p.strip() for arg in args.drop_topics for p in arg.split(",") if p.strip()]
    dropped = topics_matching(patterns, summary.channels)
    for p in patterns:
        if not topics_matching([p], summary.channels):
            print(f"seatrial: warning: --drop-topics {p!r} matches no topic of {src}", file=sys.stderr)

    def keep(topic, message) -> bool:
        t = message.publish_time or message.log_time
        return topic not in dropped and lo <= t <= hi

    replace = {}
    if A.TOPIC not in dropped:
        kept = [a for a in A.read_annotations(src) if a.end_ns >= lo and a.start_ns <= hi]
        replace = A.replacements(kept)
        if A.LOG_TOPIC in dropped:
            del replace[A.LOG_TOPIC]
    else:
        dropped.add(A.LOG_TOPIC)
    provenance = {"source": getattr(args, "cut_source", None) or os.path.basename(src), "from_ns": lo, "to_ns": hi, "dropped_topics": sorted(dropped)}
    result = rewrite(src, dst, replace=replace, keep=keep, drop_unused_channels=True,
                     metadata={CUT_METADATA: provenance})
    print(f"wrote {result.messages} messages on {result.channels} channels ({A.utc(lo)} to {A.utc(hi)}) to {dst}",
          file=sys.stderr)
    return 0
