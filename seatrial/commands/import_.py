"""``seatrial import csv DIR -o trial.mcap``: tables from another system into a dataset."""

from __future__ import annotations

NAME = "import"
HELP = "build a dataset from a folder of CSV or Parquet tables (one per stream)"
ORDER = 32
DESCRIPTION = (
    "Build a seatrial dataset (MCAP) from a folder of tables: the output of `seatrial export`, or "
    "tables from another system named after their streams (imu.csv, dvl.csv, gnss_fix.csv, "
    "gnss_velocity.csv, heading.csv, attitude_reference.csv, depth.csv, annotations.csv, "
    "raw_<device>.csv, ...). Times are int ns UTC (time_ns, optional log_time_ns), rows sorted "
    "by time; units and frames as in the column names (README, 'Exported tables: columns'). A dataset.json beside "
    "the tables gives metadata and attachments; without it a config.toml is attached. Every "
    "cell is checked: a bad one stops the import with the file and row named."
)


def add_arguments(parser) -> None:
    parser.add_argument("format", choices=("csv", "parquet", "ros2"), help="table format, or ros2 (a ROS 2 bag; needs rosbags)")
    parser.add_argument("directory", help="folder holding the tables")
    parser.add_argument("-o", "--output", required=True, metavar="FILE", help="the MCAP file to write")
    parser.add_argument("--force", action="store_true", help="replace the output file if it exists")
    parser.add_argument("--topic", action="append", default=[], metavar="ROS_TOPIC=STREAM",
                        help="ros2: read ROS_TOPIC as STREAM (/imu, /dvl, /gnss/fix, /heading, ...; empty: leave it out)")


def run(args) -> int:
    import pathlib
    import sys

    from schemas.tabular import TableError, import_tables

    out = pathlib.Path(args.output)
    if out.exists() and not args.force:
        raise TableError(str(out), "exists (use --force to replace it)")
    if out.is_dir():
        raise TableError(str(out), "is a directory")
    if args.format == "ros2":
        from seatrial.commands._ros2 import import_ros2

        return import_ros2(args.directory, out, args.topic)
    counts = import_tables(args.directory, out, args.format)
    n = len(counts)
    print(f"wrote {sum(counts.values())} messages on {n} channel{'' if n == 1 else 's'} to {out}", file=sys.stderr)
    return 0
