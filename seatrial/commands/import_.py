"""``seatrial import csv DIR -o trial.mcap``: tables from another system into a dataset;
``seatrial import <protocol> LOG... -o trial.mcap``: a device's own log through its decoder."""

from __future__ import annotations

from seatrial.commands._files import add_overwrite, refuse_file

NAME = "import"
HELP = "build a dataset from a folder of CSV or Parquet tables, or from device logs (nmea, ...)"
ORDER = 32
DESCRIPTION = (
    "Build a seatrial dataset (MCAP) from a folder of tables: the output of `seatrial export`, or "
    "tables from another system named after their streams (imu.csv, dvl.csv, gnss_fix.csv, "
    "gnss_velocity.csv, heading.csv, attitude_reference.csv, depth.csv, annotations.csv, "
    "raw_<device>.csv, ...). Times are int ns UTC (time_ns, optional log_time_ns), rows sorted "
    "by time; units and frames as in the column names (README, 'Exported tables: columns'). A dataset.json beside "
    "the tables gives metadata and attachments; without it a config.toml is attached. Every "
    "cell is checked: a bad one stops the import with the file and row named. "
    "With a protocol name instead (nmea, and every other registered protocol with an importer), the "
    "files are a device's own logs, decoded by the recorder's decoder: a receive time at the start "
    "of each line (ISO 8601 or epoch seconds) is used when present; an NMEA log without one takes "
    "its date from its RMC/ZDA sentences, or --date. The bytes are kept in /raw/<device>."
)


def add_arguments(parser) -> None:
    parser.add_argument("format", metavar="FORMAT",
                        help="csv or parquet (tables), ros2 (a ROS 2 bag; needs rosbags), or the protocol of device "
                             "logs: nmea, ubx, sbf, pd0, and every other registered protocol with an importer")
    parser.add_argument("inputs", nargs="+", metavar="INPUT",
                        help="folder holding the tables (csv, parquet), the bag (ros2), or the log files (a protocol)")
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help="the MCAP file to write")
    add_overwrite(parser, "--force", what="an existing output file (--force: the old name)")
    parser.add_argument("--device", default="", metavar="NAME",
                        help="device name of a log (frame_id, /raw/NAME; default the protocol's name)")
    parser.add_argument("--date", metavar="YYYY-MM-DD",
                        help="UTC date of a log whose sentences carry a time of day only")
    parser.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                        help="a protocol option for the decoder (repeatable; a number, true/false or text), "
                             "e.g. --option rtc_offset_s=14425.9 for a PD0 instrument clock in local time")
    parser.add_argument("--latency", type=float, default=0.0, metavar="S",
                        help="receive time minus time of validity of a log's untimed data (default 0)")
    parser.add_argument("--mapping", metavar="MAP.toml", default=None,
                        help="a mapping (docs/dataset.md): which file and column is which quantity, units, time, axes")
    parser.add_argument("--topic", action="append", default=[], metavar="ROS_TOPIC=STREAM",
                        help="ros2: read ROS_TOPIC as STREAM (/imu, /dvl, /gnss/fix, /heading, ...; empty: leave it out)")


def run(args) -> int:
    import pathlib
    import sys

    from schemas.tabular import TableError, import_tables

    if args.format == "ros2":
        from seatrial.commands._ros2 import import_ros2

        if len(args.inputs) != 1:
            raise TableError(args.inputs[1], "import ros2 takes one bag (a folder or a .mcap file)")
        out = pathlib.Path(args.output)
        refuse_file(out, args.overwrite)
        return import_ros2(args.inputs[0], out, args.topic)
    if args.format not in ("csv", "parquet"):
        from recorder.log_import import import_logs
        from seatrial.commands.simulate import parse_sets

        r = import_logs(args.format, args.inputs, args.output, device=args.device, date=args.date,
                        latency_s=args.latency, overwrite=args.overwrite, options=parse_sets(args.option, "--option", "rtc_offset_s=14425.9"))
        total = sum(r.messages.values())
        errors = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in r.counts.items() if v and k != "messages")
        print(f"wrote {total} messages ({', '.join(f'{t} {n}' for t, n in sorted(r.messages.items()))}) and "
              f"{r.raw_records} raw records to {r.output}; line times: {r.time_form}"
              + (f"; {errors}" if errors else ""), file=sys.stderr)
        for key, value in r.notes.items():
            print(f"  {key} = {value}", file=sys.stderr)
        return 0
    if len(args.inputs) != 1:
        raise TableError(args.inputs[1], f"import {args.format} takes one folder")
    args.directory = args.inputs[0]
    out = pathlib.Path(args.output)
    if out.is_dir():
        raise TableError(str(out), "is a directory")
    refuse_file(out, args.overwrite)
    if getattr(args, "mapping", None):
        from schemas.mapping import import_mapped

        counts = import_mapped(args.directory, args.mapping, out, args.format)
    else:
        counts = import_tables(args.directory, out, args.format)
    n = len(counts)
    print(f"wrote {sum(counts.values())} messages on {n} channel{'' if n == 1 else 's'} to {out}", file=sys.stderr)
    return 0
