"""Replay a trial through the navigation methods with GNSS cut at the outage start.

Interface (stable; the CLI, viz and the Method 2 module code against it)::

    METHODS = {"method1": "nav.method1", "method2": "nav.method2"}
    resolve_outage_start(trial, spec) -> int
    replay(path_or_trial, methods, outage_start=None, config=None) -> (trial, traces, summary)

Each method module exposes ``run(trial, outage_start_ns, config=None) ->
nav.trace.Trace``. The runner hands it a *blinded* copy of the trial
(:func:`blind`): the GNSS streams (``gnss_fix``, ``gnss_vel``) hold only the
epochs strictly before the outage start, and the simulator's truth streams are
removed, so a method cannot use GNSS after the outage, nor truth, even by
mistake. The evaluation (:mod:`nav.evaluate`) then runs on the full trial.

A method module may also expose ``evaluate_consistency(trace, trial,
outage_start_ns) -> dict``: it is called after the evaluation, with the full
trial (truth included: it is evaluation, not navigation), and its keys are
merged into that method's metrics (Method 2's NEES against truth).

``config`` is a mapping from method name to that method's config dict
(``{"method1": {"slip": False}}``).

The summary is one JSON-able dict::

    {"dataset": path, "outage_start_ns": int, "outage_s": float,
     "reference": "truth" | "rtk-gnss",
     "methods": {"method1": {...metrics...}, "method2": {...}}}

``runtime_s`` of each method is its wall time in ``run`` after loading, as
measured by the runner, less the time numba spent compiling or loading the
method's machine code from its cache in that run (the first run of a
process; the larger of the method's own warm-up time and numba's time under
its compiler lock). ``compile_s`` is that time plus the wait, before ``run``,
for the method's background compile (``wait_for_warm_up``, started by
``seatrial demo``: :mod:`nav.background`). A method may report a finer
figure of its own in its trace summary as ``method_runtime_s``.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import functools
import importlib
import os
import re
import threading
import time
from collections.abc import Iterable, Mapping

import numpy as np

from nav import calibration
from nav.dataset import Stream, Trial, load
from nav.trace import Trace

METHODS = {"method1": "nav.method1", "method2": "nav.method2"}

#: the GNSS streams a method may only see before the outage start
GNSS_STREAMS = ("gnss_fix", "gnss_vel")


class ReplayError(Exception):
    """A replay cannot be run as asked (unknown method, bad outage start, method not available)."""


def method_names(spec: str | Iterable[str]) -> list[str]:
    """Method names from a CLI-style spec: "1", "2", "both", "method1", or a list of those."""
    items = [spec] if isinstance(spec, str) else list(spec)
    out: list[str] = []
    for item in items:
        s = str(item).strip().lower()
        names = list(METHODS) if s in ("both", "all") else [f"method{s}" if s.isdigit() else s]
        for n in names:
            if n not in METHODS:
                raise ReplayError(f"unknown method {item!r}: choose 1, 2 or both")
            if n not in out:
                out.append(n)
    return out


def load_method(name: str):
    """Import a method module lazily; one clear line if it is not there yet."""
    if name not in METHODS:
        raise ReplayError(f"unknown method {name!r}: choose one of {', '.join(METHODS)}")
    try:
        module = importlib.import_module(METHODS[name])
    except ModuleNotFoundError as exc:
        if exc.name == METHODS[name]:
            raise ReplayError(f"{name} is not available in this version of seatrial ({METHODS[name]} is missing)") from None
        raise
    if not hasattr(module, "run"):
        raise ReplayError(f"{name} is not available in this version of seatrial ({METHODS[name]} has no run())")
    return module


_DURATION = re.compile(r"^\s*([0-9]*\.?[0-9]+)\s*(ms|s|sec|min|m|h)?\s*$", re.IGNORECASE)
_UNIT_S = {None: 1.0, "s": 1.0, "sec": 1.0, "ms": 1e-3, "min": 60.0, "m": 60.0, "h": 3600.0}


def parse_time(spec: str | float, start_ns: int, option: str = "--outage-start") -> int:
    """A time given on the command line, in int ns since the Unix epoch.

    ``spec`` is an offset from ``start_ns`` (a number of seconds, or "900",
    "900s", "15min", "0.25h", "250ms"), or a UTC time in ISO 8601
    ("2020-10-28T01:10:00Z"; a time without a zone is taken as UTC). ``option``
    names the option in the error, a ReplayError of one line.
    """
    if isinstance(spec, (int, float, np.integer, np.floating)) and not isinstance(spec, bool):
        return int(start_ns) + round(float(spec) * 1e9)
    text = str(spec).strip()
    m = _DURATION.match(text)
    if m:
        return int(start_ns) + round(float(m.group(1)) * _UNIT_S[(m.group(2) or "").lower() or None] * 1e9)
    try:
        when = _dt.datetime.fromisoformat(text.replace("Z", "+00:00").replace("z", "+00:00"))
    except ValueError:
        raise ReplayError(f"{option} {text!r}: give seconds from the trial start (900, 15min) "
                          "or a UTC time (2020-10-28T01:10:00Z)") from None
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    delta = when - _dt.datetime(1970, 1, 1, tzinfo=_dt.UTC)
    return (delta.days * 86400 + delta.seconds) * 1_000_000_000 + delta.microseconds * 1000


def resolve_outage_start(trial: Trial, spec: str | float | None) -> int:
    """The outage start in int ns.

    ``spec`` is None (the trial's marked start, ``Trial.outage_start_ns``) or
    a time as :func:`parse_time` reads it. It must fall inside the trial.
    """
    start, end = trial.start_ns, trial.end_ns
    if spec is None:
        t = trial.outage_start_ns
        if t is None:
            raise ReplayError(f"{trial.path or 'trial'}: no outage start is marked in the trial: give --outage-start")
        t = int(t)
    else:
        t = parse_time(spec, start)
    if not (start < t < end):
        what = "the trial's marked outage start" if spec is None else "outage start"
        hint = ": give --outage-start" if spec is None else ""
        raise ReplayError(f"{what} {_iso(t)} is outside the trial ({_iso(start)} to {_iso(end)}){hint}")
    return t


def _iso(t_ns: int) -> str:
    return _dt.datetime.fromtimestamp(t_ns // 1_000_000_000, _dt.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def blind(trial: Trial, outage_start_ns: int) -> Trial:
    """A copy of ``trial`` a method may see: GNSS strictly before the outage, no truth streams."""
    streams: dict[str, Stream] = {}
    for name, s in trial.streams.items():
        if name.startswith("truth"):
            continue
        streams[name] = s.between(None, outage_start_ns) if name in GNSS_STREAMS else s
    info = {k: v for k, v in trial.info.items()}
    return Trial(streams=streams, info=info, annotations=list(trial.annotations), config_toml=trial.config_toml, path=trial.path)


#: the columns of each input stream that must be finite for a sample to be used
FINITE_INPUTS = {"imu": ("omega_ib_b", "f_ib_b")}


def finite_inputs(trial: Trial) -> Trial:
    """The trial without input samples whose values are NaN or infinite, each stream's count said once.

    Such a sample is damage (no sensor of the contract reports NaN rates): a
    method would carry it into every later state. A DatasetWarning names the
    stream and the count; a stream left empty by it is an error.
    """
    import warnings

    from schemas.dataset import CorruptDatasetError, DatasetWarning

    for group, columns in FINITE_INPUTS.items():
        stream = trial.streams.get(group)
        if not stream:
            continue
        ok = np.ones(len(stream), dtype=bool)
        for c in columns:
            values = stream[c]
            ok &= np.isfinite(values).reshape(len(stream), -1).all(axis=1)
        bad = int((~ok).sum())
        if not bad:
            continue
        topic = f"/{group}"
        if bad == len(stream):
            raise CorruptDatasetError(trial.path or None, f"{topic}: every sample has NaN or infinite values")
        warnings.warn(DatasetWarning(f"{trial.path}: {topic}: {bad} samples with NaN or infinite values left out"), stacklevel=2)
        trial.streams[group] = stream.slice(ok)
    return trial


@contextlib.contextmanager
def _machine_code_time():
    """Seconds numba spent compiling or loading machine code from its cache for this thread while the block ran.

    Both happen under numba's compiler lock, whose start (before the lock is
    taken: the wait for it counts) and end are events of numba's public event
    API (``numba:compiler_lock``); a TimingListener counts the outermost
    acquisitions only, and only those of the thread that entered the block
    (the methods of a replay step in threads of their own, the reader loads
    its decoder in another: nav.stream_replay). Yields a function returning
    the seconds so far (0.0 when nothing was compiled or loaded).
    """
    from numba.core import event

    listener = _thread_timing_listener()()
    with event.install_listener("numba:compiler_lock", listener):
        yield lambda: listener.duration if listener.done else 0.0


@functools.cache
def _thread_timing_listener():
    """numba's TimingListener counting the events of the thread that made it only (the class)."""
    from numba.core import event

    class ThreadTimingListener(event.TimingListener):
        def __init__(self):
            super().__init__()
            self.thread = threading.get_ident()

        def on_start(self, e):
            if threading.get_ident() == self.thread:
                super().on_start(e)

        def on_end(self, e):
            if threading.get_ident() == self.thread:
                super().on_end(e)

    return ThreadTimingListener


def wait_for_warm_up(module) -> float:
    """Wait for a method's background compile (its ``wait_for_warm_up``, if it has one); the seconds waited."""
    wait = getattr(module, "wait_for_warm_up", None)
    return float(wait()) if callable(wait) else 0.0


def replay(path_or_trial: str | os.PathLike | Trial, methods: str | Iterable[str] = ("method1",),
           outage_start: str | float | None = None, config: Mapping[str, dict] | None = None,
           stream: bool = False) -> tuple[Trial, dict[str, Trace], dict]:
    """Load (if a path), run the methods with GNSS cut at the outage start, evaluate each; see the module docstring.

    ``stream`` (a path only): read the trial in time blocks and step the methods over them
    (:func:`nav.stream_replay.replay_blocks`: flat memory, the same results); the trial returned then holds
    of the IMU only the rows the evaluation reads, and its long arrays and the traces' are read-only, on disk
    (:mod:`nav.spill`). A trial that cannot be streamed is loaded whole.
    """
    from nav.evaluate import evaluate

    names = method_names(methods)
    config = dict(config or {})
    for k in config:
        if k not in METHODS:
            raise ReplayError(f"config for unknown method {k!r}")
    modules = {n: load_method(n) for n in names}
    if stream and not isinstance(path_or_trial, Trial):
        from nav.stream_replay import replay_blocks

        done = replay_blocks(path_or_trial, names, outage_start, config)
        if done is not None:
            return done
    trial = path_or_trial if isinstance(path_or_trial, Trial) else load(path_or_trial)
    trial = finite_inputs(calibration.apply(trial))  # the dataset's calibration metadata (seatrial check --apply)
    t_out = resolve_outage_start(trial, outage_start)
    seen = blind(trial, t_out)
    traces: dict[str, Trace] = {}
    metrics: dict[str, dict] = {}
    reference = None
    for n in names:
        waited_s = wait_for_warm_up(modules[n])
        with _machine_code_time() as numba_s:
            t0 = time.perf_counter()
            trace = modules[n].run(seen, t_out, config.get(n))
            wall = time.perf_counter() - t0
        # never the compile: the method's own warm-up (which holds its numba time), or numba's time in the run
        run_compile_s = max(float(trace.summary.get("compile_s", 0.0) or 0.0), numba_s())
        compile_s = waited_s + run_compile_s
        if "runtime_s" in trace.summary:
            trace.summary.setdefault("method_runtime_s", trace.summary["runtime_s"])
        trace.summary["runtime_s"] = wall - run_compile_s
        trace.summary["compile_s"] = compile_s
        metrics[n] = evaluate(trace, trial, t_out)
        metrics[n]["compile_s"] = compile_s
        # a method's own checks against the full trial (e.g. Method 2's NEES against truth)
        extra = getattr(modules[n], "evaluate_consistency", None)
        if callable(extra):
            metrics[n].update(extra(trace, trial, t_out))
        reference = metrics[n].get("reference", reference)
        traces[n] = trace
    outage_s = max((m.get("outage_s") or 0.0) for m in metrics.values()) if metrics else (trial.end_ns - t_out) * 1e-9
    summary = {
        "dataset": str(trial.path),
        "outage_start_ns": int(t_out),
        "outage_s": outage_s,
        "reference": reference,
        "methods": metrics,
    }
    return trial, traces, summary
