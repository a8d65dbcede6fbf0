"""Batch tasks: an input (a dataset path or a simulated trial) times a preset times a parameter grid.

    parse_grid(["method2.heading_aid=none,gyrocompass", "method1.slip=true,false"]) -> {key: [values]}
    expand(inputs, presets, grid, methods, outage_start=None) -> [task, ...]
    task_key(task) -> str    (content hash of the input, the resolved config, the methods, the version)
    run_job([task, ...]) -> [row, ...]  (in a worker: load or simulate one input once, replay it per task)
    run_task(task) -> row

A task is a plain dict (it pickles and prints): ``input`` (the dataset path,
or ``sim:SCENARIO:SEED``), ``path`` or ``scenario``/``seed``/``duration_s``,
``preset``, ``params`` (``{"method2.heading_aid": "gyrocompass"}``), ``methods``
and ``outage_start``. The worker reads the dataset itself by path; a row
holds the replay JSON's metrics flattened (``method1.max_horizontal_error_m``,
nested tables as ``method1.stage_times_s.setup``), the runtime, the seatrial
version and, for a task that failed, its error line (and no metrics).
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import json
import os
import pathlib
import time

from nav.replay import METHODS

#: the metric keys that are wall times: they differ from run to run, everything else must not
TIMING_KEYS = ("runtime_s", "stage_times_s", "filter_loop_s", "compile_s", "load_s", "simulate_s", "cpu_s")


def version() -> str:
    from importlib.metadata import PackageNotFoundError
    from importlib.metadata import version as _v

    try:
        return _v("seatrial")
    except PackageNotFoundError:
        return "unknown"


def is_timing(column: str) -> bool:
    return any(part.endswith(TIMING_KEYS) for part in column.split("."))


def _split_values(text: str) -> list[str]:
    """Split on the commas outside brackets and quotes ("0.05,0.11", "[0,0,2.6],[0,0,0]")."""
    out, depth, quote, cur = [], 0, None, ""
    for ch in text:
        if quote:
            quote = None if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur)
            cur = ""
            continue
        cur += ch
    out.append(cur)
    return [v.strip() for v in out]


def parse_grid(items: list[str]) -> dict[str, list]:
    """``--set METHOD.KEY=V1,V2`` strings to ``{"METHOD.KEY": [V1, V2]}``; values are TOML (a bare word: a string)."""
    import tomllib

    grid: dict[str, list] = {}
    for item in items:
        key, sep, text = item.partition("=")
        key = key.strip()
        method, dot, name = key.partition(".")
        if not sep or not dot or not name or not text.strip():
            raise ValueError(f"--set {item!r}: expected METHOD.KEY=V1[,V2...], e.g. --set method2.heading_aid=none,gyrocompass")
        if method not in METHODS:
            raise ValueError(f"--set {item!r}: {method!r} is not a method (known: {', '.join(METHODS)})")
        values = []
        for v in _split_values(text):
            try:
                values.append(tomllib.loads(f"v = {v}")["v"])
            except tomllib.TOMLDecodeError:
                values.append(v)
        if key in grid:
            raise ValueError(f"--set {key}: given twice")
        grid[key] = list(dict.fromkeys(json.dumps(v) for v in values))
        grid[key] = [json.loads(v) for v in grid[key]]
    return grid


def expand_inputs(patterns: list[str]) -> list[str]:
    """Dataset paths from paths and globs, in order, each once; ValueError for a pattern matching nothing."""
    out: list[str] = []
    for pat in patterns:
        hits = sorted(glob.glob(pat)) if glob.has_magic(pat) else [pat]
        if not hits:
            raise ValueError(f"{pat}: no dataset matches")
        for h in hits:
            if not glob.has_magic(pat) and not os.path.exists(h):
                raise ValueError(f"{h}: no such file")
            if h not in out:
                out.append(h)
    return out


def expand(paths: list[str], sims: list[tuple[str, int]], presets: list[str], grid: dict[str, list],
           methods: list[str], duration_s: float | None = None, sim_overrides: dict | None = None,
           outage_start: str | None = None) -> list[dict]:
    """Every (input, preset, parameter combination): one task each, in a stable order."""
    inputs = [{"input": str(p), "path": str(p)} for p in paths]
    inputs += [{"input": f"sim:{sc}:{seed}", "scenario": sc, "seed": int(seed), "duration_s": duration_s,
                "sim_overrides": dict(sim_overrides or {})} for sc, seed in sims]
    keys = list(grid)
    tasks = []
    for inp in inputs:
        for preset in presets:
            for combo in itertools.product(*(grid[k] for k in keys)):
                tasks.append({**inp, "preset": preset, "params": dict(zip(keys, combo)),
                              "methods": list(methods), "outage_start": outage_start})
    return tasks


def config_of(task: dict) -> dict[str, dict]:
    """The replay config: the preset's tables with the task's parameters over them."""
    from nav.presets import load_preset

    config = load_preset(task["preset"])
    for key, value in task["params"].items():
        method, _, name = key.partition(".")
        config.setdefault(method, {})[name] = value
    return config


def _file_hash(path: pathlib.Path, h) -> None:
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)


def content_hash(task: dict) -> str:
    """sha256 of the dataset's bytes, or of the simulated trial's recipe (scenario file, seed, duration, overrides)."""
    h = hashlib.sha256()
    if task.get("path"):
        from schemas.dataset_set import members

        p = pathlib.Path(task["path"])
        # a rotated set's folder: its members (what nav.dataset.load reads of it), by name within it
        files = [pathlib.Path(q) for q in members(p)] if p.is_dir() else [p]
        for q in files:
            h.update(str(q.relative_to(p) if p.is_dir() else "").encode())
            _file_hash(q, h)
    else:
        from sim.scenario import _builtin_path

        sc = task["scenario"]
        src = pathlib.Path(sc) if pathlib.Path(sc).is_file() else _builtin_path(sc)
        h.update(pathlib.Path(src).read_bytes())
        h.update(json.dumps([task["seed"], task.get("duration_s"), task.get("sim_overrides")], sort_keys=True).encode())
    return h.hexdigest()


def task_key(task: dict, content: str | None = None) -> str:
    """The identity a result is kept under: input content, resolved config, methods, outage start, version."""
    ident = {"content": content or content_hash(task), "config": config_of(task), "methods": task["methods"],
             "outage_start": task.get("outage_start"), "version": version()}
    return hashlib.sha256(json.dumps(ident, sort_keys=True, default=str).encode()).hexdigest()[:24]


def _flatten(prefix: str, value, out: dict) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}", v, out)
    elif isinstance(value, (list, tuple)):
        out[prefix] = json.dumps(value)
    else:
        out[prefix] = value


def base_row(task: dict) -> dict:
    row = {"task_key": task.get("key"), "content_sha256": task.get("content"), "input": task["input"],
           "path": task.get("path"),
           "scenario": task.get("scenario"), "seed": task.get("seed"), "duration_s": task.get("duration_s"),
           "preset": task["preset"], "methods": ",".join(task["methods"]),
           "params": json.dumps(task["params"], sort_keys=True)}
    for k, v in task["params"].items():
        row[f"set.{k}"] = json.dumps(v) if isinstance(v, (list, dict)) else v
    row.update({"seatrial_version": version(), "error": None})
    return row


def _error_line(exc: BaseException, task: dict) -> str:
    from seatrial.cli import describe_error

    line = describe_error(exc)
    if task.get("path") and str(task["path"]) not in line:
        line = f"{task['path']}: {line}"
    return line


def _source(task: dict):
    if task.get("path"):
        from nav.dataset import load

        return load(task["path"]), "load_s"  # here, in the worker: the scheduler only ever sees the path
    import sim

    return sim.simulate(task["scenario"], seed=task["seed"], duration_s=task.get("duration_s"),
                        overrides=task.get("sim_overrides") or None).as_trial(), "simulate_s"


def run_job(tasks: list[dict]) -> list[dict]:
    """Tasks of one input in a worker: read (or simulate) the trial once, replay it per task, return metrics only.

    A row's ``load_s``/``simulate_s`` is the input's whole time; its ``runtime_s`` and ``cpu_s`` are the
    task's replay plus its share of the input's time (so they sum to the work done).
    """
    from nav.replay import replay

    t0, c0 = time.perf_counter(), time.process_time()
    rows = [base_row(t) for t in tasks]
    content = tasks[0].get("content")
    if content is None:  # a file the client has not hashed: hashed here, where it is read
        try:
            content = content_hash(tasks[0])
        except OSError as exc:
            content = f"unreadable:{exc}"
        todo = []
        for task, row in zip(tasks, rows):
            row["task_key"] = task_key(task, content)
            row["content_sha256"] = content
            if row["task_key"] in set(task.get("done_keys") or ()):
                row["skip"] = True  # its row is in the table already: not replayed again
            else:
                todo.append((task, row))
        if not todo:
            return rows
        tasks, rows_todo = [t for t, _ in todo], [r for _, r in todo]
    else:
        rows_todo = rows
    rows_all, rows = rows, rows_todo
    try:
        source, what = _source(tasks[0])
    except Exception as exc:  # noqa: BLE001 - a failed task is a row with its error line, the batch goes on
        line = _error_line(exc, tasks[0])
        for row in rows:
            row["error"] = line
        source, what = None, None
    wall, cpu = (time.perf_counter() - t0) / len(tasks), (time.process_time() - c0) / len(tasks)
    shared = time.perf_counter() - t0
    for task, row in zip(tasks, rows):
        t1, c1 = time.perf_counter(), time.process_time()
        if source is not None:
            row[what] = shared
            try:
                _, traces, summary = replay(source, task["methods"], outage_start=task.get("outage_start"),
                                            config=config_of(task))
                del traces  # never sent back: the scheduler holds metrics only
                row.update({"outage_start_ns": int(summary["outage_start_ns"]), "outage_s": summary["outage_s"],
                            "reference": summary["reference"]})
                for name, metrics in summary["methods"].items():
                    _flatten(name, metrics, row)
            except Exception as exc:  # noqa: BLE001 - as above
                row["error"] = _error_line(exc, task)
        row["runtime_s"] = wall + time.perf_counter() - t1
        row["cpu_s"] = cpu + time.process_time() - c1  # this worker's CPU time: the wall time on a quiet machine
    return rows_all


def run_task(task: dict) -> dict:
    """One task alone: :func:`run_job` of it."""
    return run_job([task])[0]


__all__ = ["TIMING_KEYS", "base_row", "config_of", "content_hash", "expand", "expand_inputs", "is_timing",
           "parse_grid", "run_job", "run_task", "task_key", "version"]
