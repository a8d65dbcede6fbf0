"""``seatrial report``: replay a trial and write the static report (PNG figures and report.md)."""

from __future__ import annotations

from seatrial.commands._files import add_overwrite, refuse_file, refuse_folder

NAME = "report"
ORDER = 34
HELP = "replay a trial and write a report: figures like the paper's and a results table (Markdown)"
DESCRIPTION = (
    "Replay a trial through the navigation methods (GNSS cut at the outage start) and write into DIR: "
    "trajectory.png, horizontal_error.png (also as % of distance run), north_east_error.png, heading_error.png, "
    "attitude_error.png, speed_error.png, bias_estimates.png and dvl_calibration.png (against truth when the "
    "trial has it), consistency.png (NEES/NIS with chi-square bounds) and report.md, the paper's table of results "
    "beside this run's. Errors carry the filter's own sd envelope; on the paper's kind of trial (tokyo-bay "
    "scenarios) the paper's values are dashed reference lines. docs/viz.md, 'What the report shows'."
)


def add_arguments(parser) -> None:
    from seatrial.replay_options import add_replay_options

    parser.add_argument("path", nargs="+", help="the trial (MCAP), or a rotated set as one trial: its files, a glob or its folder")
    parser.add_argument("-o", "--output", required=True, metavar="DIR", help="folder for the report (created)")
    add_replay_options(parser, default_method="both")
    parser.add_argument("--rrd", metavar="PATH", default=None, help="also write the Rerun recording")
    add_overwrite(parser, what="the files of a report folder that is not empty, and an existing --rrd")


def run(args) -> int:
    from schemas.dataset_set import single
    from seatrial.commands.view import replay_available, say_missing
    from viz.report import check_report_dir, write_report

    args.path = single(args.path)
    check_report_dir(args.output)  # before the replay, not after it
    refuse_folder(args.output, args.overwrite)
    if args.rrd:
        from viz.recording import check_rrd_path

        check_rrd_path(args.rrd)
        refuse_file(args.rrd, args.overwrite)
    trial, traces, summary, missing = replay_available(args.path, args.method, args.outage_start, args)
    say_missing(missing)
    files = write_report(trial, traces, summary, args.output, missing=missing)
    if args.rrd:
        from viz.recording import write_rrd

        size = write_rrd(trial, traces, summary, args.rrd, outage_start_ns=summary["outage_start_ns"])
        print(f"recording: {args.rrd}, {size / 1e6:.1f} MB")
    print(f"report: {files[-1]} ({len(files) - 1} figures beside it)")
    return 0
