"""seatrial reparse: parse a recording again from its raw channels."""

from __future__ import annotations

NAME = "reparse"
HELP = "re-parse a recording's /raw/<device> channels into a new dataset"
ORDER = 13


def add_arguments(p) -> None:
    p.add_argument("input", nargs="+", help="a recording with /raw/<device> channels, or a rotated set of them as one "
                                            "recording (its files, a glob or its folder): one new dataset")
    p.add_argument("-o", "--output", required=True, help="the new MCAP file")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file (default: refuse)")
    p.add_argument("--config", help="trial config to use instead of the one attached to the recording")


def run(args) -> int:
    from recorder.config import load_config
    from recorder.reparse import reparse

    from recorder.output import check_output_path
    from schemas.dataset_set import is_set, one_file, single

    config = load_config(args.config) if args.config else None
    if is_set(single(args.input)):  # the output refused before the merge, not after it
        check_output_path(args.output, overwrite=args.overwrite)
    with one_file(args.input, args.output) as source:  # a set: merged beside the output for the while
        r = reparse(source, args.output, config=config, overwrite=args.overwrite)
    parsed = ", ".join(f"{t} {n}" for t, n in sorted(r.parsed.items()))
    print(f"{r.output}: {r.raw_records} raw records re-parsed into {parsed or 'nothing'}; {r.copied} records copied")
    return 0
