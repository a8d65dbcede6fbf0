"""``seatrial card trial.mcap [--set key=value ...] [--from card.toml] [--check]``: the dataset card.

Without options it prints the card. ``--set`` / ``--unset`` / ``--from``
change it (the dataset is rewritten atomically, every other record kept);
``--check`` lists what a receiver would miss and exits 1 when anything is.
Keys: :mod:`schemas.card`.
"""

from __future__ import annotations

NAME = "card"
HELP = "show, set or check the dataset card (vessel, devices, mounting, area, date, licence, ...)"
ORDER = 35
DESCRIPTION = (
    "The card says what a receiver of the dataset needs to know: description; vessel.name, "
    "vessel.length_m, vessel.type; devices.<device>.make|model|serial|firmware; mounting.description, "
    "mounting.method (how it was measured); area; date; sea_state; operator; contact; licence (SPDX, "
    "e.g. CC-BY-4.0). It is the metadata record seatrial.card, shown by `seatrial info`. A new card "
    "starts from the vessel and device models the dataset already names. --check lists what is missing "
    "(exit 1 if anything)."
)


def add_arguments(parser) -> None:
    parser.add_argument("dataset", nargs="+", help="the MCAP file; showing and --check also take a rotated set as one "
                                                  "trial: its files, a glob or its folder")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="set a key (repeatable)")
    parser.add_argument("--unset", action="append", default=[], metavar="KEY", help="remove a key (repeatable)")
    parser.add_argument("--from", dest="from_file", metavar="CARD.toml", help="set every key of a TOML file")
    parser.add_argument("--check", action="store_true", help="list what a receiver would miss; exit 1 if anything")
    parser.add_argument("--json", action="store_true", help="print the card as JSON")


def run(args) -> int:
    import json
    import sys

    from schemas import card as C
    from schemas.dataset import DATASET_METADATA, DatasetReader, decode_metadata_values
    from schemas.dataset_set import DatasetSet, is_set, refuse_set, single

    path = single(args.dataset)
    if args.set or args.unset or args.from_file:
        refuse_set(path, "card --set/--unset/--from")
    card = C.read_card(path)
    if args.set or args.unset or args.from_file:
        new = json.loads(json.dumps(card))
        seeded = []
        if not card:
            info = decode_metadata_values(DatasetReader(path).metadata().get(DATASET_METADATA, {}))
            seeded = C.seed_from_dataset(new, info)
        if args.from_file:
            import tomllib

            try:
                with open(args.from_file, "rb") as f:
                    C.merge(new, tomllib.load(f), args.from_file)
            except tomllib.TOMLDecodeError as exc:
                raise C.CardError(f"{args.from_file}: not TOML: {exc}") from None
        for item in args.set:
            key, sep, value = item.partition("=")
            if not sep:
                raise C.CardError(f"--set {item!r}: give KEY=VALUE")
            C.set_value(new, key.strip(), value)
        for key in args.unset:
            if not C.known_key(key):
                C.parse_value(key, "")  # the unknown-key error
            C.unset(new, key)
        C.write_card(path, new)
        card = new
        if seeded:
            print(f"card: started from the dataset's {', '.join(seeded)}", file=sys.stderr)
        print(f"card: {len(C.flatten(card))} keys written to {path}", file=sys.stderr)
    if args.check:
        if is_set(path):  # the members' seatrial.dataset metadata are the same (DatasetSet.open checks it)
            ds = DatasetSet.open(path, say_gaps=False)
            info, path = decode_metadata_values(ds.members[0].info), ds.name
        else:
            info = decode_metadata_values(DatasetReader(path).metadata().get(DATASET_METADATA, {}))
        gaps = C.missing(card, info)
        for key, why in gaps:
            print(f"missing: {key}: {why}" if not why.endswith("check it") else f"check: {key}: {why}")
        if gaps:
            print(f"seatrial: {path}: a receiver would miss {len(gaps)} item{'' if len(gaps) == 1 else 's'} "
                  f"(seatrial card {path} --set KEY=VALUE)", file=sys.stderr)
            return 1
        print(f"{path}: the card is complete")
        return 0
    if args.json:
        json.dump(card, sys.stdout, indent=2, sort_keys=True)
        sys.stdout.write("\n")
    elif not (args.set or args.unset or args.from_file):
        if is_set(path):
            path = DatasetSet.open(path, say_gaps=False).name
        flat = C.flatten(card)
        if not flat:
            print(f"{path}: no card yet (seatrial card {path} --set vessel.name=... ; --check lists the keys)")
        width = max((len(k) for k in flat), default=0)
        for k, v in flat.items():
            print(f"{k.ljust(width)}  {v}")
    return 0
