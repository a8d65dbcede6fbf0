"""``seatrial view``: replay a trial and open the Rerun viewer on every intermediate.

    seatrial view trial.mcap [--method both] [--outage-start X] [--rrd out.rrd] [--no-spawn]
    seatrial view out.rrd

The recording is written first (``viz.recording.write_rrd``, blueprint
embedded), then the viewer is started on it, detached, so it stays open when
this command returns. Whatever methods this version has are run; a missing one
is named, not fatal.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from seatrial.replay_options import add_replay_options, method_configs
from seatrial.commands._files import add_overwrite, refuse_file

NAME = "view"
ORDER = 32
HELP = "replay a trial and open the Rerun viewer on it (map, attitude, every intermediate)"
DESCRIPTION = (
    "Replay a trial through the navigation methods (GNSS cut at the outage start), write a Rerun recording "
    "with its layout embedded and open the viewer on it. Given a .rrd, just open it."
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", nargs="+", help="the trial (MCAP), or a recording (.rrd) to open as it is; or a rotated set as one trial: its files, a glob or its folder")
    add_replay_options(parser, default_method="both")
    parser.add_argument("--rrd", metavar="PATH", default=None,
                        help="where to write the recording (default: <trial>.rrd in the system's temp folder, "
                             "replaced each time)")
    add_overwrite(parser, what="an existing --rrd recording")
    parser.add_argument("--no-spawn", action="store_true", help="write the recording, do not start the viewer")
    parser.add_argument("--bind", default="127.0.0.1", metavar="ADDR",
                        help="address the viewer may listen on (default 127.0.0.1: this machine only)")


def replay_available(path, method_spec: str, outage_start=None, args=None):
    """Replay with every asked-for method this version has: (trial, traces, summary, missing)."""
    from nav.replay import ReplayError, load_method, method_names, replay

    names = method_names(method_spec)
    method_configs(args, names)  # a bad option is refused before the trial is loaded
    available, missing = [], []
    for n in names:
        try:
            load_method(n)
            available.append(n)
        except ReplayError:
            missing.append(n)
    if not available:
        raise ReplayError(f"none of {', '.join(names)} is available in this version of seatrial")
    config = method_configs(args, available)
    # streamed (flat memory): the report and the recording draw the non-IMU streams and the traces, which the
    # block replay gives (on disk past a bounded memory, nav.spill), not the IMU's raw samples
    trial, traces, summary = replay(path, available, outage_start=outage_start, config=config, stream=True)
    from seatrial.commands.replay import say_mounting, say_warnings

    say_mounting(trial)
    say_warnings(traces)
    return trial, traces, summary, missing


def say_missing(missing: list[str]) -> None:
    if missing:
        print(f"seatrial: not available in this version, not run: {', '.join(missing)}", file=sys.stderr)


def _has_display() -> bool:
    if sys.platform in ("win32", "darwin"):
        return True
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def open_viewer(rrd: Path, bind: str = "127.0.0.1", executable: str | None = None):
    """Start the Rerun viewer on a recording, detached; returns the process."""
    import subprocess

    from viz.errors import ViewerError
    from viz.live import rerun_executable

    if not _has_display():
        raise ViewerError(f"no display to open the viewer on; the recording is {rrd}: "
                          f"open it with `rerun {rrd}` where there is a screen")
    exe = executable or rerun_executable()
    try:
        proc = subprocess.Popen([exe, str(rrd), "--bind", bind], stdin=subprocess.DEVNULL,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True,
                                env=dict(os.environ, RERUN_APP_ONLY="true"))
    except OSError as exc:
        raise ViewerError(f"cannot start the Rerun viewer ({exe}): {exc.strerror or exc}") from None
    try:
        code = proc.wait(timeout=1.5)
    except subprocess.TimeoutExpired:
        return proc  # running: the person has it on screen
    raise ViewerError(f"the Rerun viewer exited at once (code {code}); the recording is {rrd}")


def default_rrd_path(trial_path: str) -> Path:
    import tempfile

    return Path(tempfile.gettempdir()) / f"seatrial-{Path(trial_path).stem}.rrd"


def run(args) -> int:
    from schemas.dataset_set import is_set, single

    args.path = single(args.path)
    path = Path(args.path if not isinstance(args.path, list) else args.path[0])
    if path.suffix == ".rrd" and not is_set(args.path):
        if not path.is_file():
            raise FileNotFoundError(2, "No such file or directory", str(path))
        rrd = path
    else:
        from viz.recording import check_rrd_path, write_rrd

        if args.rrd:
            check_rrd_path(args.rrd)  # before the replay, not after it
            refuse_file(args.rrd, args.overwrite)
        trial, traces, summary, missing = replay_available(args.path, args.method, args.outage_start, args)
        say_missing(missing)
        rrd = Path(args.rrd) if args.rrd else default_rrd_path(str(path))
        size = write_rrd(trial, traces, summary, rrd, outage_start_ns=summary["outage_start_ns"])
        print(f"recording: {rrd}, {size / 1e6:.1f} MB")
    if args.no_spawn:
        return 0
    proc = open_viewer(rrd, bind=args.bind)
    print(f"viewer started (pid {proc.pid}) on {rrd}")
    return 0
