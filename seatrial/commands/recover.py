"""seatrial recover: save what survives of a cut-short or damaged recording as a valid, indexed MCAP."""

from __future__ import annotations

NAME = "recover"
HELP = "save what survives of a truncated or damaged recording (killed recorder, power cut, bad copy) as a valid indexed MCAP"
ORDER = 12


def add_arguments(p) -> None:
    p.add_argument("input", help="the broken MCAP file (of a rotated set: the damaged member, one at a time)")
    p.add_argument("-o", "--output", required=True, help="the recovered MCAP file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file (default: refuse)")


def run(args) -> int:
    from recorder.recover import recover
    from schemas.dataset import DatasetError
    from schemas.dataset_set import is_set

    if is_set(args.input):
        raise DatasetError(args.input, "recover takes one file, the set's damaged one (a set reads its files whole); "
                                       "the recovered file then reads in the set in its place")
    r = recover(args.input, args.output, overwrite=args.overwrite)
    span = ""
    if r.first_ns is not None:
        span = f", {(r.last_ns - r.first_ns) / 1e9:.1f} s of data"
    print(f"{r.output}: {r.messages} messages on {r.channels} channels{span} (the input was {r.input_state})")
    for start, end, why in r.skipped[:20]:
        print(f"  skipped bytes {start}-{end} ({end - start} bytes): {why}")
    if len(r.skipped) > 20:
        print(f"  ... and {len(r.skipped) - 20} more damaged spans skipped")
    if r.lost is None:
        print("  messages lost: unknown (the input's summary did not survive to count them)")
    elif r.lost:
        print(f"  messages lost: {r.lost} (counted against the input's own statistics)")
    if r.orphans:
        n = sum(r.orphans.values())
        ids = ", ".join(str(k) for k in sorted(r.orphans))
        print(f"  {n} messages left out: no record of their channel ({ids}) survived, so nothing can decode them")
    if r.unverified:
        print(f"  not verified (kept, and marked in the output's seatrial.recover metadata): {', '.join(r.unverified)}")
    for note in r.notes:
        print(f"  note: {note}")
    return 0
