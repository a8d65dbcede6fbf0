"""``seatrial export trial.mcap --format csv|parquet -o DIR``: one table per stream."""

from __future__ import annotations

from seatrial.commands._files import add_overwrite, refuse_folder

NAME = "export"
HELP = "write a dataset as one CSV or Parquet table per stream (plus dataset.json and attachments)"
ORDER = 31
DESCRIPTION = (
    "Write every stream of a dataset as its own table (imu.csv, dvl.csv, gnss_fix.csv, ...), with "
    "time_ns and log_time_ns in int ns UTC, SI units and the frames of the data contract in the "
    "column names, plus dataset.json (metadata, channels, attachments) and the attachments "
    "themselves (config.toml). `seatrial import` reads the folder back. Columns: README, 'Exported tables: columns'."
)


def add_arguments(parser) -> None:
    parser.add_argument("dataset", nargs="+", help="the MCAP file, or a rotated set as one trial: its files, a glob or its folder")
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the tables (created)")
    parser.add_argument("--format", choices=("csv", "parquet", "ros2"), default="csv",
                        help="table format (default csv; parquet needs pyarrow), or ros2: a ROS 2 bag (-o x.mcap: one MCAP "
                             "file; else a rosbag2 folder; needs rosbags)")
    add_overwrite(parser, "--force", what="files in a folder that is not empty (--force: the old name)")


def run(args) -> int:
    import pathlib
    import sys

    from schemas.tabular import TableError, export_dataset

    from schemas.dataset_set import single

    args.dataset = single(args.dataset)
    out = pathlib.Path(args.output)
    if args.format == "ros2":
        from seatrial.commands._ros2 import export_ros2

        return export_ros2(args.dataset, out, args.overwrite)
    if out.exists():
        if not out.is_dir():
            raise TableError(str(out), "exists and is not a directory")
        refuse_folder(out, args.overwrite)
    info = export_dataset(args.dataset, out, args.format)
    tables = [c for c in info["channels"] if c.get("file")]
    rows = sum(c["count"] for c in tables)
    n_att = len(info["attachments"])
    print(f"wrote {len(tables)} tables ({rows} rows), {n_att} attachment{'' if n_att == 1 else 's'} "
          f"and dataset.json to {out}", file=sys.stderr)
    return 0
