"""``seatrial info trial.mcap [--json]``: what a dataset holds.

Channels with schema, count, rate and time span; gaps (per channel, intervals
much longer than its median period); the ``seatrial.dataset`` metadata;
attachments; annotations. ``--json`` prints one JSON object (see
:func:`build_report` for its keys).
"""

from __future__ import annotations

NAME = "info"
HELP = "show a dataset's channels, rates, time span, gaps, metadata and annotations"
ORDER = 30
DESCRIPTION = (
    "Show what a dataset (MCAP) holds: channels with schema, message count, rate and time span; "
    "gaps (intervals longer than --gap-factor times a channel's median period); the "
    "seatrial.dataset metadata; attachments; annotations. --json prints one JSON object with "
    "channels (topic -> count, schema, rate_hz, ...), start_ns, end_ns, metadata, gaps, "
    "attachments and annotations."
)

#: a gap is an interval longer than this many median periods
GAP_FACTOR = 5.0
#: channels with fewer messages get no rate or gap analysis
MIN_FOR_RATE = 3
#: most gaps listed per channel (the JSON gives the total too)
MAX_GAPS = 1000
#: channels whose messages are events, not a sampled stream: no gap analysis
EVENT_TOPICS = ("/annotations", "/annotations/log")


def add_arguments(parser) -> None:
    parser.add_argument("dataset", nargs="+", help="the MCAP file, or a rotated set as one trial: its files, a glob or "
                                                   "its folder (then also its members and the gaps between them)")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    parser.add_argument("--gap-factor", type=float, default=GAP_FACTOR, metavar="K",
                        help=f"report intervals longer than K median periods as gaps (default {GAP_FACTOR:g})")


def run(args) -> int:
    import json
    import sys

    if not args.gap_factor > 1:
        raise ValueError("--gap-factor must be greater than 1")
    from schemas.dataset_set import single

    report = build_report(single(args.dataset), gap_factor=args.gap_factor)
    if args.json:
        json.dump(_strict_json(report), sys.stdout, indent=2, allow_nan=False, default=str)
        sys.stdout.write("\n")
    elif sys.stdout.isatty():
        _print_rich(report)
    else:
        sys.stdout.write(format_text(report))
    return 0


# --------------------------------------------------------------------------- analysis


def build_report(path, *, gap_factor: float = GAP_FACTOR) -> dict:
    """Scan a dataset and describe it as plain data (what ``--json`` prints).

    Keys: ``path``, ``size_bytes``, ``library``, ``profile``, ``start_ns``,
    ``end_ns`` (int ns UTC, sensor time, None when empty), ``start_utc``,
    ``end_utc``, ``duration_s``, ``message_count``, ``chunks``, ``channels``
    (topic -> ``count``, ``schema``, ``encoding``, ``rate_hz`` (1 / median
    period), ``mean_rate_hz`` ((count - 1) / span), ``median_period_s``, ``first_ns``, ``last_ns``, ``gap_count``),
    ``gaps`` (topic -> list of ``start_ns``, ``end_ns``, ``duration_s``; only
    channels with gaps), ``warnings`` (lines the reader had to say: CRCs not
    carried, chunks or records repeated or out of order, channels whose schema
    is not the contract's), ``metadata`` (record name -> values, the
    ``seatrial.dataset`` values decoded from JSON), ``attachments`` (``name``,
    ``media_type``, ``size_bytes``), ``annotations`` (``start_ns``, ``end_ns``,
    ``label``, ``text``), ``card`` (the ``seatrial.card`` record decoded, or None).
    """
    import numpy as np

    from schemas.dataset import DATASET_METADATA, DatasetReader, decode_metadata_values

    import warnings

    from schemas.dataset import DatasetWarning
    from schemas import dataset_set

    members = None
    with warnings.catch_warnings():  # said in the report instead
        warnings.simplefilter("ignore", DatasetWarning)
        if dataset_set.is_set(path):
            ds = dataset_set.DatasetSet.open(path, say_gaps=False)
            members = dataset_set.describe(ds)
            s = dataset_set.summary(ds)
        else:
            s = DatasetReader(path).summary()
    channels: dict[str, dict] = {}
    gaps: dict[str, list] = {}
    for topic, c in sorted(s.channels.items()):
        entry = {
            "count": c.count, "schema": c.schema, "encoding": c.encoding, "rate_hz": None,
            "mean_rate_hz": None, "median_period_s": None, "first_ns": c.first_ns, "last_ns": c.last_ns, "gap_count": 0,
        }
        if c.count >= MIN_FOR_RATE:
            t = np.sort(np.frombuffer(c.times, dtype=np.int64))
            span = int(t[-1] - t[0])
            if span > 0:
                dt = np.diff(t)
                median = float(np.median(dt))
                entry["median_period_s"] = median * 1e-9
                # the sampling rate (1 / median period), robust to gaps; the mean beside it
                entry["rate_hz"] = round(1e9 / median, 6) if median > 0 else None
                entry["mean_rate_hz"] = round((c.count - 1) / (span * 1e-9), 6)
                if topic not in EVENT_TOPICS and median > 0:
                    where = np.flatnonzero(dt > gap_factor * median)
                    entry["gap_count"] = int(where.size)
                    if where.size:
                        gaps[topic] = [
                            {"start_ns": int(t[i]), "end_ns": int(t[i + 1]), "duration_s": float(dt[i]) * 1e-9}
                            for i in where[:MAX_GAPS]
                        ]
        channels[topic] = entry
    from schemas.card import CARD_METADATA, decode as decode_card

    metadata = {}
    for name, values in s.metadata.items():
        metadata[name] = decode_metadata_values(values) if name == DATASET_METADATA else dict(values)
    card = decode_card(s.metadata[CARD_METADATA]) if CARD_METADATA in s.metadata else None
    if card is not None:
        metadata[CARD_METADATA] = card
    start, end = s.start_ns, s.end_ns
    return {
        "path": s.path,
        "size_bytes": s.size_bytes,
        "library": s.library,
        "profile": s.profile,
        "start_ns": start,
        "end_ns": end,
        "start_utc": None if start is None else utc(start),
        "end_utc": None if end is None else utc(end),
        "duration_s": None if start is None else (end - start) * 1e-9,
        "message_count": sum(c.count for c in s.channels.values()),
        "chunks": s.chunks,
        "channels": channels,
        "gaps": gaps,
        "metadata": metadata,
        "attachments": [{"name": n, "media_type": m, "size_bytes": size} for n, m, size in s.attachments],
        "annotations": [{"start_ns": a, "end_ns": b, "label": label, "text": text} for a, b, label, text in s.annotations],
        "warnings": list(s.warnings),
        "card": card,
        **({} if members is None else {"set": members}),
    }


def _strict_json(obj):
    """NaN and infinities (possible in a stranger's metadata) become null: the output stays strict JSON."""
    import math

    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _strict_json(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_strict_json(v) for v in obj]
    return obj


def utc(t_ns: int) -> str:
    """ISO 8601 UTC with milliseconds: ``2023-11-14 22:13:20.000Z``."""
    import datetime as dt

    sec, ns = divmod(int(t_ns), 1_000_000_000)
    d = dt.datetime.fromtimestamp(sec, dt.timezone.utc)
    return d.strftime("%Y-%m-%d %H:%M:%S") + f".{ns // 1_000_000:03d}Z"


def duration(seconds: float | None) -> str:
    """``1h 10m 05.2s`` style."""
    if seconds is None:
        return "-"
    if seconds >= 60:
        seconds = round(seconds, 1)  # so that 59.99 s shows as 1m 00.0s, never 60.0s
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    if h >= 1:
        return f"{int(h)}h {int(m):02d}m {s:04.1f}s"
    if m >= 1:
        return f"{int(m)}m {s:04.1f}s"
    return f"{s:.3f}s"


def _size(n: int) -> str:
    for unit, k in (("GiB", 2**30), ("MiB", 2**20), ("KiB", 2**10)):
        if n >= k:
            return f"{n / k:.1f} {unit}"
    return f"{n} B"


def _rate(r: float | None) -> str:
    return "-" if r is None else f"{r:.3g}"


def _value(v) -> str:
    import json

    return v if isinstance(v, str) else json.dumps(v, sort_keys=True)


# --------------------------------------------------------------------------- output


def _sections(report: dict):
    """(title, header, rows) of each table, shared by the plain and the rich output."""
    ch_rows = []
    for topic, c in report["channels"].items():
        span = None if c["first_ns"] is None else (c["last_ns"] - c["first_ns"]) * 1e-9
        ch_rows.append([topic, c["schema"].removeprefix("seatrial.v1."), str(c["count"]), _rate(c["rate_hz"]), duration(span), str(c["gap_count"])])
    yield "Channels", ["topic", "schema", "messages", "Hz", "span", "gaps"], ch_rows
    if report.get("set"):
        import os

        rows = [[os.path.basename(m["path"]), "-" if m["start_ns"] is None else utc(m["start_ns"]),
                 "-" if m["end_ns"] is None else utc(m["end_ns"]), str(m["messages"])] for m in report["set"]["members"]]
        yield "Files of the set (in time order)", ["file", "first message", "last message", "messages"], rows
        if report["set"]["gaps"]:
            rows = [[os.path.basename(g["after"]), os.path.basename(g["before"]), utc(g["start_ns"]), utc(g["end_ns"]),
                     duration(g["duration_s"])] for g in report["set"]["gaps"]]
            yield "Gaps between files", ["after", "before", "from", "to", "duration"], rows
    gap_rows = []
    for topic, gs in report["gaps"].items():
        for g in gs[:20]:
            gap_rows.append([topic, utc(g["start_ns"]), utc(g["end_ns"]), duration(g["duration_s"])])
        more = report["channels"][topic]["gap_count"] - min(len(gs), 20)
        if more > 0:
            gap_rows.append([topic, f"... {more} more", "", ""])
    if gap_rows:
        yield "Gaps", ["topic", "from (UTC)", "to (UTC)", "length"], gap_rows
    if report.get("card"):
        from schemas.card import flatten

        yield "Card", ["key", "value"], [[k, _value(v)] for k, v in flatten(report["card"]).items()]
    for name, values in report["metadata"].items():
        if name != "seatrial.card":
            yield f"Metadata {name}", ["key", "value"], [[k, _value(v)] for k, v in values.items()]
    if report["attachments"]:
        yield "Attachments", ["name", "media type", "size"], [[a["name"], a["media_type"], _size(a["size_bytes"])] for a in report["attachments"]]
    if report["annotations"]:
        rows = [[utc(a["start_ns"]), duration((a["end_ns"] - a["start_ns"]) * 1e-9) if a["end_ns"] > a["start_ns"] else "instant",
                 a["label"], a["text"]] for a in report["annotations"]]
        yield "Annotations", ["start (UTC)", "length", "label", "text"], rows


def _overview(report: dict) -> list[str]:
    lines = [f"{report['path']}: {_size(report['size_bytes'])}, {report['message_count']} messages on "
             f"{len(report['channels'])} channels in {report['chunks']} chunks"]
    if report["start_ns"] is not None:
        lines.append(f"time span: {report['start_utc']} to {report['end_utc']} ({duration(report['duration_s'])})")
    else:
        lines.append("time span: no messages")
    if report["library"]:
        lines.append(f"written by: {report['library']}")
    for text in report.get("warnings", []):
        lines.append(f"warning: {text}")
    return lines


def format_text(report: dict) -> str:
    """Plain aligned text (what ``info`` prints when stdout is not a terminal)."""
    out = _overview(report)
    for title, header, rows in _sections(report):
        out.append("")
        out.append(f"{title}:")
        table = [header] + rows
        widths = [max(len(r[i]) for r in table) for i in range(len(header))]
        for r in table:
            out.append("  " + "  ".join(cell.ljust(w) for cell, w in zip(r, widths)).rstrip())
    return "\n".join(out) + "\n"


def _print_rich(report: dict) -> None:
    from rich.console import Console
    from rich import box
    from rich.table import Table

    console = Console()
    for line in _overview(report):
        console.print(line, highlight=False)
    for title, header, rows in _sections(report):
        table = Table(title=title, title_justify="left", box=box.SIMPLE_HEAD)
        for i, h in enumerate(header):
            last = i == len(header) - 1 and title != "Channels"
            table.add_column(h, justify="right" if title == "Channels" and i in (2, 3, 5) else "left",
                             no_wrap=not last, overflow="fold")
        for r in rows:
            table.add_row(*r)
        console.print(table)
