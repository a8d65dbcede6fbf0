"""seatrial record: capture the trial's live devices into MCAP."""

from __future__ import annotations

NAME = "record"
HELP = "record live devices (serial, UDP, TCP, capture files) into an MCAP dataset"
ORDER = 10
DESCRIPTION = (
    "Record every device of a trial config into MCAP: every byte on /raw/<device>, parsed messages on "
    "their channels, the clock model on /recorder/clock, health on /recorder/diagnostics. "
    "Ctrl-C or SIGTERM finishes the file cleanly; a killed recorder's file is saved by `seatrial recover`. "
    "A device that cannot be opened, is lost or falls silent is named on stderr (once, and again when it is back); "
    "the exit status is 3 when a configured device delivered no byte during the whole run."
)

#: exit status when a configured device delivered nothing during the whole run (the file is still valid)
EXIT_NO_DATA = 3


def add_arguments(p) -> None:
    p.add_argument("config", help="trial config (TOML), see docs/recorder.md")
    p.add_argument("-o", "--output", required=True, help="output MCAP file (with rotation: the stem of <stem>-NNN.mcap)")
    p.add_argument("--duration", type=float, metavar="S", help="stop after S seconds")
    p.add_argument("--rotate-size", type=float, metavar="MB", help="start a new file past this size (MB)")
    p.add_argument("--rotate-duration", type=float, metavar="S", help="start a new file every S seconds")
    p.add_argument("--no-fsync", action="store_true", help="do not fsync at each flush (faster, less safe)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output file (default: refuse)")
    p.add_argument("--rerun", nargs="?", const="spawn", metavar="ADDR",
                   help="stream live data to a Rerun viewer: spawn one (default) or connect to ADDR")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--status", dest="status", action="store_true", default=None, help="always draw the status line")
    g.add_argument("--no-status", dest="status", action="store_false", help="never draw the status line")
    p.add_argument("-q", "--quiet", action="store_true", help="no summary at the end")
    p.add_argument("--nav", metavar="1|2|both", default=None,
                   help="navigate live while recording (Method 1, Method 2 or both; [nav] in the config, "
                        "see docs/recorder.md): solutions on /nav/<method>/solution (Method 1's provisional "
                        "current position on /nav/method1/provisional), in the Rerun view, "
                        "and as NMEA when [output.nmea] is set")
    p.add_argument("--mark-socket", metavar="PATH", default=None,
                   help="where `seatrial mark` reaches this recording (default: a private per-user socket; 'off': none)")


def _live_viewer(spec: str, config):
    """The --rerun callback: viz.live's logger, imported only when asked for."""
    try:
        from viz.live import LiveLogger
    except ImportError as exc:
        from recorder.errors import RecorderError

        raise RecorderError(f"--rerun: the live viewer is not available ({exc})") from None
    return LiveLogger.for_recorder(spec, config)


def _with_events(viewer):
    """The viewer's per-message callback, plus the recorder's events (gaps, rotation, clock steps) as text."""
    on_message = viewer.on_message

    def callback(topic, message, log_time_ns):
        if topic == "/recorder/diagnostics" and message.message:
            viewer.event(message.time_ns, "recorder", message.message, "warn" if "disconnected" in message.message else "info")
        else:
            on_message(topic, message, log_time_ns)

    return callback


def _mark_socket(spec: str | None) -> str | None:
    if spec == "off":
        return None
    from recorder.marks import default_socket_path

    return spec or default_socket_path()


def run(args) -> int:
    import signal
    import sys

    from recorder.config import load_config
    from recorder.errors import ConfigError
    from recorder.session import Recorder

    config = load_config(args.config)
    if args.duration is not None and args.duration <= 0:
        raise ValueError("--duration must be positive")
    for name in ("rotate_size", "rotate_duration"):
        v = getattr(args, name)
        if v is not None and v < 0:
            raise ConfigError(None, f"--{name.replace('_', '-')} must be >= 0")
    on_message = None
    viewer = None
    if args.rerun:
        viewer = _live_viewer(args.rerun, config)
        on_message = _with_events(viewer)
    show = sys.stderr.isatty() if args.status is None else args.status
    status = None
    if show:
        from recorder.status import StatusLine

        status = StatusLine()

    def alert(text: str) -> None:
        line = f"seatrial: {text}"
        if status is not None:  # above the live status line
            status.console.print(line, markup=False, highlight=False, soft_wrap=True)
        else:
            print(line, file=sys.stderr, flush=True)

    nav = _live_nav(args.nav, config) if args.nav else None
    if nav is not None:
        from nav.live import freeze_setup, warm_up

        warm_up(list(nav.runners))   # the methods' machine code loaded now, not at the first step or the outage
        freeze_setup()               # what is loaded now is not walked by the full garbage collections of the recording
    if nav is None and config.output.nmea is not None:
        print(f"seatrial: {config.path}: [output.nmea] is set but --nav is not given: no NMEA output", file=sys.stderr)

    from recorder.transports import check_captures

    check_captures(config.devices)  # a capture file that is not there: one line, not a retry loop
    rec = Recorder(
        config, args.output, duration_s=args.duration,
        rotate_bytes=None if args.rotate_size is None else int(args.rotate_size * 1e6),
        rotate_seconds=args.rotate_duration, fsync=False if args.no_fsync else None,
        on_message=on_message, on_status=status, overwrite=args.overwrite, on_alert=alert,
        mark_socket=_mark_socket(args.mark_socket), nav=nav,
    )

    def _stop(signum, _frame):
        if rec.stopping:  # asked twice: stop now (the file is ended at its last complete record)
            raise KeyboardInterrupt
        rec.stop(signal.Signals(signum).name)

    keys = None
    if status is not None and sys.stdin.isatty():  # the status line's mark key
        import getpass

        from recorder.marks import KeyMarks

        user = getpass.getuser()
        keys = KeyMarks(sys.stdin.fileno(), lambda: rec.mark("marked from the status line", author=user))
        if keys.start():
            status.hint = "m: mark"
    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    if hasattr(signal, "SIGXFSZ"):
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file size limit becomes EFBIG, handled as a full disk
    try:
        result = rec.run()
    finally:
        if keys is not None:
            keys.close()
        for s, h in old.items():
            signal.signal(s, h)
        if status is not None:
            status.stop()
        if viewer is not None and hasattr(viewer, "close"):
            viewer.close()
    if not args.quiet:
        files = ", ".join(result.files)
        print(f"recorded {result.messages} messages in {result.duration_s:.1f} s to {files} ({result.stopped_by})")
        for name, d in result.devices.items():
            if d["bytes"] == 0:
                print(f"  {name}: NOTHING RECEIVED ({_why_nothing(d)})")
                continue
            errs = d["checksum_errors"] + d["parse_errors"]
            print(f"  {name}: {d['messages']} messages, {d['bytes']} bytes, {errs} bad sentences/frames, "
                  f"{d['garbage_bytes']} garbage bytes, {d['reconnects']} reconnects, {d['dropped']} dropped by the device"
                  + (f", {d['dropped_bytes']} bytes dropped (the writer could not keep up)" if d.get("dropped_bytes") else ""))
    if nav is not None and not args.quiet:
        print(_nav_summary(nav, rec))
    silent = result.silent_devices
    if silent:
        why = "; ".join(f"{n}: {_why_nothing(result.devices[n])}" for n in silent)
        print(f"seatrial: no data from {', '.join(silent)} during the whole recording ({why})", file=sys.stderr)
        return EXIT_NO_DATA
    return 0


def _live_nav(spec: str, config):
    """The --nav runner (nav.live), from the config's [nav] table; a bad setting is one line naming the config."""
    from nav.live import LiveNav, LiveNavError
    from nav.method2.config import Method2Error
    from recorder.errors import ConfigError

    n = config.nav
    guard = None
    if n.integrity:
        from nav.integrity.live import LiveIntegrity

        guard = LiveIntegrity()
    try:
        nav = LiveNav(spec, config.dataset_info(), {"method1": n.method1, "method2": n.method2},
                      gnss_until=n.gnss_until, holdback_s=n.holdback_s, checkpoint_s=n.checkpoint_s, keep_s=n.keep_s,
                      on_block=guard, background_start=True)
    except (LiveNavError, Method2Error, ValueError) as exc:
        raise ConfigError(config.path, f"--nav {spec}: {exc}") from None
    nav.guard = guard
    if guard is not None:
        guard.nav = nav
    nmea = config.output.nmea
    if nmea is not None and nmea.method and nmea.method not in nav.runners:
        raise ConfigError(config.path, f"output.nmea.method: {nmea.method} is not run by --nav {spec}")
    return nav


def _nav_summary(nav, rec) -> str:
    import numpy as np

    lags = np.array(rec.nav_lags, float) / 1e9
    lag = (f"lag behind the newest IMU sample median {np.median(lags):.2f} s, max {lags.max():.2f} s"
           if len(lags) else "no IMU data")
    prov = f" (and {nav.provisionals} provisional Method 1 rows)" if nav.provisionals else ""
    parts = [f"live navigation: {nav.solutions} solutions{prov}, {lag}, {nav.cpu_s:.1f} s CPU"]
    if nav.cut_ns is not None:
        from schemas.annotations import utc

        parts.append(f"GNSS not used from {utc(nav.cut_ns)}")
    if nav.store.late:
        parts.append(f"{nav.store.late} rows arrived after the horizon passed them (replay may differ there)")
    for name, err in nav.errors.items():
        parts.append(f"{name} stopped: {err}")
    parts += getattr(nav, "notes", [])
    for name, r in nav.runners.items():
        if name not in nav.errors and r.state is None:
            parts.append(f"{name}: no solution ({getattr(r, 'waiting', '') or 'no outage start: Method 1 dead-reckons from one'})")
    if rec.nmea is not None:
        parts.append(f"NMEA: {rec.nmea.sent} sends to {rec.nmea.config.transport}, {rec.nmea.errors} failures")
    return "; ".join(parts)


def _why_nothing(d: dict) -> str:
    if not d["ever_connected"]:
        return f"never opened: {d['last_error']}" if d["last_error"] else "never opened"
    return "connected, but no byte arrived"
