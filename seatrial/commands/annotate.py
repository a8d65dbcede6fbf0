"""``seatrial annotate trial.mcap add|list|remove|import|export``: a dataset's annotations.

    seatrial annotate trial.mcap add --start 15min [--end 16min] --label turn [--note "hard to port"]
    seatrial annotate trial.mcap list [--json]
    seatrial annotate trial.mcap remove ID [ID ...]
    seatrial annotate trial.mcap import marks.csv
    seatrial annotate trial.mcap export marks.csv
    seatrial annotate 'trial-*.mcap' list          (list and export: a rotated set as one trial)

Times as ``replay --outage-start`` takes them: seconds from the trial start
(``900``, ``15min``, ``250ms``) or a UTC time (``2023-11-14T22:20:00Z``).
Changes rewrite the dataset atomically (:mod:`schemas.rewrite`): every other
record is carried over unchanged, and the original stays as it was if
anything fails.
"""

from __future__ import annotations

NAME = "annotate"
HELP = "add, list, remove, import or export a dataset's annotations (labelled time spans)"
ORDER = 33
DESCRIPTION = (
    "Mark what happened when in a dataset: `add --start T [--end T] --label L [--note N]`, "
    "`list [--json]`, `remove ID`, `import FILE.csv`, `export FILE.csv`. Times as replay's "
    "--outage-start takes them: seconds from the trial start (900, 15min) or a UTC time "
    "(2023-11-14T22:20:00Z). Annotations are on /annotations (seatrial.v1.Annotation) and mirrored "
    "on /annotations/log (foxglove.Log) for Foxglove's Log panel. The file is rewritten atomically; "
    "every other record is kept as it was."
)


ACTIONS = ("add", "list", "remove", "import", "export")


def _paths_then_action(parse):
    """``parser.parse_known_args`` taking every path before the action as the dataset (a set's files).

    argparse splits positionals by their count only: with a dataset of one
    or more paths, ``a.mcap export b.csv`` would give the dataset ``a.mcap
    export`` and the action ``b.csv``. So argparse knows one path, and the
    first word that names an action ends the paths: argparse is given the
    first of them (and any option among them), the rest are put back after.
    """
    def parse_known_args(args=None, namespace=None):
        import sys

        args = list(sys.argv[1:] if args is None else args)
        at = next((k for k, a in enumerate(args) if a in ACTIONS), None)
        paths = [a for a in args[:at] if not a.startswith("-")] if at else []
        if not paths:
            return parse(args, namespace)
        ns, extra = parse([a for a in args[:at] if a.startswith("-")] + paths[:1] + args[at:], namespace)
        ns.dataset = paths
        return ns, extra

    return parse_known_args


def add_arguments(parser) -> None:
    parser.parse_known_args = _paths_then_action(parser.parse_known_args)
    parser.add_argument("dataset", metavar="DATASET [DATASET ...]", help="the MCAP file; list and export also take a rotated set as one "
                                                  "trial: its files, a glob or its folder")
    sub = parser.add_subparsers(dest="action", metavar="ACTION", required=True)  # its names: ACTIONS
    p = sub.add_parser("add", help="add one annotation")
    p.add_argument("--start", required=True, metavar="T", help="start: seconds from the trial start (900, 15min) or a UTC time")
    p.add_argument("--end", metavar="T", help="end (default: the start, an instant)")
    p.add_argument("--label", required=True, help="machine-readable label, e.g. turn, gnss-interference")
    p.add_argument("--note", default="", help="free text for a person")
    p.add_argument("--author", default=None, help="who made it (default: your user name)")
    p.add_argument("--tag", action="append", default=[], help="a keyword (repeatable)")
    p = sub.add_parser("list", help="list the annotations")
    p.add_argument("--json", action="store_true", help="print a JSON list")
    p = sub.add_parser("remove", help="remove annotations by id (as `list` shows them)")
    p.add_argument("ids", nargs="+", metavar="ID")
    p = sub.add_parser("import", help="add the annotations of a CSV file (columns as `export` writes them)")
    p.add_argument("csv", metavar="FILE.csv")
    p = sub.add_parser("export", help="write the annotations to a CSV file ('-' for stdout)")
    p.add_argument("csv", metavar="FILE.csv")


def run(args) -> int:
    import getpass
    import json
    import sys
    import time

    from schemas import annotations as A
    from schemas.dataset_set import refuse_set, single

    path = single(args.dataset)
    if args.action not in ("list", "export"):
        refuse_set(path, f"annotate {args.action}")
    anns = A.read_annotations(path)
    if args.action == "list":
        rows = [_as_dict(a, A) for a in anns]
        if args.json:
            json.dump(rows, sys.stdout, indent=2)
            sys.stdout.write("\n")
        else:
            for r in sorted(rows, key=lambda r: (r["start_ns"], r["id"])):
                span = "" if r["end_ns"] == r["start_ns"] else f" to {r['end_utc']} ({(r['end_ns'] - r['start_ns']) / 1e9:.1f} s)"
                who = f" [{r['author']}]" if r["author"] else ""
                note = f"  {r['note']}" if r["note"] else ""
                print(f"{r['id']}  {r['start_utc']}{span}  {r['label']}{who}{note}")
        return 0
    if args.action == "export":
        if args.csv == "-":
            n = A.to_csv(anns, sys.stdout)
        else:
            with open(args.csv, "w", newline="", encoding="utf-8") as f:
                n = A.to_csv(anns, f)
            print(f"wrote {n} annotation{'' if n == 1 else 's'} to {args.csv}", file=sys.stderr)
        return 0

    start_ns, end_ns = _span(path)
    parse = _parser(start_ns)
    if args.action == "add":
        t0 = parse(args.start, "--start")
        t1 = t0 if args.end is None else parse(args.end, "--end")
        a = A.Annotation(start_ns=t0, end_ns=t1, label=args.label.strip(), text=args.note,
                         author=args.author if args.author is not None else _user(getpass),
                         created_ns=time.time_ns(), tags=args.tag)
        _check(a, start_ns, end_ns, f"{path}: ", A)
        a.id = A.new_id(a, (A.effective_id(x) for x in anns))
        A.write_annotations(path, anns + [a])
        print(f"added {a.id}: {a.label} at {A.utc(a.start_ns)}", file=sys.stderr)
    elif args.action == "remove":
        ids = {A.effective_id(a): a for a in anns}
        unknown = [i for i in args.ids if i not in ids]
        if unknown:
            raise A.AnnotationError(f"{path}: no annotation with id {', '.join(unknown)} (see `seatrial annotate {path} list`)")
        keep = [a for a in anns if A.effective_id(a) not in set(args.ids)]
        A.write_annotations(path, keep)
        print(f"removed {len(anns) - len(keep)} annotation{'' if len(anns) - len(keep) == 1 else 's'}", file=sys.stderr)
    elif args.action == "import":
        with open(args.csv, newline="", encoding="utf-8") as f:
            new = A.from_csv(f, args.csv, lambda text: parse(text, "time"))
        taken = {A.effective_id(x) for x in anns}
        added = []
        for a in new:
            _check(a, start_ns, end_ns, f"{args.csv}: ", A)
            if a.id and a.id in taken:
                continue  # already there (an export imported back)
            a.id = a.id or A.new_id(a, taken)
            taken.add(a.id)
            added.append(a)
        A.write_annotations(path, anns + added)
        print(f"imported {len(added)} annotation{'' if len(added) == 1 else 's'} "
              f"({len(new) - len(added)} already there)", file=sys.stderr)
    return 0


def _user(getpass) -> str:
    try:
        return getpass.getuser()
    except Exception:  # no user name in this environment
        return ""


def _span(path) -> tuple[int, int]:
    from schemas.dataset import DatasetError, DatasetReader

    s = DatasetReader(path).summary()
    data = [c for t, c in s.channels.items() if not t.startswith("/annotations") and c.first_ns is not None]
    if not data:
        raise DatasetError(path, "has no messages to annotate")
    return min(c.first_ns for c in data), max(c.last_ns for c in data)


def _parser(start_ns: int):
    from nav.replay import parse_time

    return lambda text, option: parse_time(text, start_ns, option)


def _check(a, start_ns: int, end_ns: int, where: str, A) -> None:
    if not a.label:
        raise A.AnnotationError(f"{where}an annotation needs a label")
    if a.end_ns < a.start_ns:
        raise A.AnnotationError(f"{where}the end ({A.utc(a.end_ns)}) is before the start ({A.utc(a.start_ns)})")
    if a.start_ns > end_ns or a.end_ns < start_ns:
        raise A.AnnotationError(f"{where}{A.utc(a.start_ns)} to {A.utc(a.end_ns)} is outside the trial "
                                f"({A.utc(start_ns)} to {A.utc(end_ns)})")


def _as_dict(a, A) -> dict:
    return {"id": A.effective_id(a), "start_ns": a.start_ns, "end_ns": a.end_ns, "start_utc": A.utc(a.start_ns),
            "end_utc": A.utc(a.end_ns), "label": a.label, "note": a.text, "author": a.author,
            "created_ns": a.created_ns, "tags": list(a.tags)}
