"""The ``seatrial`` command line: wires the rooms together, nothing more.

Subcommands live one per module in :mod:`seatrial.commands`; each module
defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``
and keeps heavy imports inside ``run`` so that ``seatrial --help`` is quick.

Errors reach a person as one line on stderr (``seatrial: trial.mcap: not an
MCAP file``) with a non-zero exit; ``--debug`` shows the traceback instead.
"""

from __future__ import annotations

import argparse
import gc
import importlib
import os
import pkgutil
import sys
import warnings

import seatrial.commands as _commands

EXIT_ERROR = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


def _command_modules():
    for info in sorted(pkgutil.iter_modules(_commands.__path__), key=lambda i: i.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"seatrial.commands.{info.name}")
        if hasattr(module, "run") and hasattr(module, "NAME"):
            yield module


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="seatrial",
        description="Record, replay, inspect and share sea-trial data for GNSS-denied navigation.",
    )
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser.set_defaults(_subparsers={})
    for module in sorted(_command_modules(), key=lambda m: getattr(m, "ORDER", 50)):
        p = sub.add_parser(module.NAME, help=module.HELP, description=getattr(module, "DESCRIPTION", module.HELP))
        parser.get_default("_subparsers")[module.NAME] = p
        module.add_arguments(p)
        # `seatrial info x.mcap --debug` as well as `seatrial --debug info x.mcap`
        p.add_argument("--debug", action="store_true", default=argparse.SUPPRESS,
                       help="show the full traceback on errors")
        p.set_defaults(_run=module.run)
    return parser


def describe_error(exc: BaseException) -> str:
    """One line for a person, from any exception."""
    if isinstance(exc, OSError) and exc.strerror:
        name = exc.filename
        return f"{name}: {exc.strerror}" if name else exc.strerror
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    if isinstance(exc, MemoryError):
        return "out of memory"
    if _is_expected(exc):
        return text or type(exc).__name__
    return f"internal error: {type(exc).__name__}: {text} (run with --debug for the traceback)"


def _is_expected(exc: BaseException) -> bool:
    """Errors that are about the input, not bugs: the rooms' own hierarchies and bad arguments."""
    module = type(exc).__module__.split(".")[0]
    return module in {"schemas", "recorder", "nav", "viz", "sim", "seatrial"} or isinstance(exc, (ValueError, OSError))


def _say_warning(fallback):
    """A dataset's (and numba's cache's) warnings as one line each on stderr (``seatrial: warning: trial.mcap: ...``),
    each said once."""
    said: set[str] = set()

    def show(message, category, filename, lineno, file=None, line=None):
        from schemas.dataset import DatasetWarning
        from schemas.jitcache import CacheWarning

        if not issubclass(category, (DatasetWarning, CacheWarning)):
            return fallback(message, category, filename, lineno, file, line)
        text = str(message).strip().splitlines()[0] if str(message).strip() else category.__name__
        if text not in said:
            said.add(text)
            print(f"seatrial: warning: {text}", file=sys.stderr)

    return show


def main(argv: list[str] | None = None) -> int:
    """Run one command; ``argv`` None: the program's own arguments (the ``seatrial`` entry point)."""
    parser = build_parser()
    args, extra = parser.parse_known_args(argv)
    if extra:  # a mistyped option: the subcommand's usage, not the top level's
        (args._subparsers.get(args.command) or parser).error(f"unrecognized arguments: {' '.join(extra)}")
    if getattr(args, "_run", None) is None:
        parser.print_help(sys.stderr)
        return EXIT_USAGE
    debug = args.debug or bool(os.environ.get("SEATRIAL_DEBUG"))
    try:
        return _run(args, debug)
    finally:
        if argv is None:
            # The program ends here, and everything alive now lives until its exit: the collector need
            # not walk it again. Python's finalization otherwise collects over numba's typing objects
            # (some 100k) several times, 0.3 s quiet and a second under load after every replay. Nothing
            # is skipped: atexit handlers and file closing still run. (Not when called as a library,
            # main([...]) in a test: that process goes on and must be able to collect.)
            gc.freeze()


def _run(args, debug: bool) -> int:
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _say_warning(warnings.showwarning)
            return int(args._run(args) or 0)
    except KeyboardInterrupt:
        if debug:
            raise
        print("seatrial: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except BrokenPipeError:
        # stdout closed early (e.g. `seatrial info x | head`): not an error worth a line
        try:
            sys.stdout = open(os.devnull, "w")
        except OSError:
            pass
        return EXIT_ERROR
    except Exception as exc:  # one line for a person, never a traceback
        if debug:
            raise
        print(f"seatrial: {_naming_input(args, exc, describe_error(exc))}", file=sys.stderr)
        return EXIT_ERROR


def _naming_input(args, exc: BaseException, line: str) -> str:
    """Every error line names its file: a navigation error about the command's input trial gets its path."""
    source = getattr(args, "path", None)
    if source and type(exc).__module__.split(".")[0] == "nav" and str(source) not in line:
        return f"{source}: {line}"
    return line


if __name__ == "__main__":
    sys.exit(main())
