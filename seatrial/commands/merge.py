"""``seatrial merge SET -o trial.mcap``: a rotated set written as one file.

SET is the set's files, a glob or its folder (schemas/dataset_set.py); it is
checked as every command checks a set (same trial, no overlap, a gap said)
and written by :func:`schemas.dataset_set.merge`: every message carried
over, metadata and attachments once, the file written beside its name and
renamed when it reads back.
"""

from __future__ import annotations

from seatrial.commands._files import add_overwrite, refuse_file

NAME = "merge"
HELP = "write a rotated set (trial-000.mcap, trial-001.mcap, ...) as one dataset"
ORDER = 35
DESCRIPTION = (
    "Write a rotated recording (its files, a glob like 'trial-*.mcap', or its folder) as one dataset. "
    "The files are checked to be one trial (the same seatrial.dataset metadata and config, no overlap; "
    "a gap between two files is said) and taken in time order; every message is carried over, "
    "metadata records and attachments once."
)


def add_arguments(parser) -> None:
    parser.add_argument("dataset", nargs="+", help="the set: its files, a glob, or its folder")
    parser.add_argument("-o", "--output", required=True, metavar="TRIAL.mcap", help="the merged file")
    add_overwrite(parser, what="an existing output file")


def run(args) -> int:
    import sys

    from schemas.dataset_set import merge, single

    refuse_file(args.output, args.overwrite)
    result = merge(single(args.dataset), args.output)
    print(f"wrote {result.messages} messages on {result.channels} channels to {args.output}", file=sys.stderr)
    return 0
