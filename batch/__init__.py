"""The batch room: many replays at once, on a local process pool or on Dask (``seatrial batch``).

    run_batch(tasks, out=None, engine=None, force=False, progress=None) -> (rows, skipped)

Tasks (:mod:`batch.tasks`: a dataset path or a simulated trial, a preset and
parameters) go to an :class:`batch.engine.Engine` in jobs of one input each
(:func:`group`); each worker reads its dataset itself (or simulates it) once
per job, replays it once per task and returns one row of metrics per task. With ``out``, the rows are
kept in ``out/results.parquet`` (rewritten every 10 s, or ten times the last
rewrite's time if longer, while the batch runs and at the end, so an interrupted batch keeps what it finished), and a
rerun takes a task's row from it when its key (the input's content hash
(sha256; kept in ``out/hashes.json`` under the file's size and mtime),
the resolved config, the methods and the seatrial version) is there without
an error; ``force`` reruns everything. The client hashes nothing it has not
seen: a new or changed file (or a folder) is hashed by the worker that reads
it, which then skips the tasks whose key has a row already (the client sends
it the keys of that input's rows). Only :mod:`batch.engine` imports Dask.
"""

from __future__ import annotations

import pathlib
import time
from collections.abc import Callable

from batch.engine import Engine, EngineError
from batch.tasks import base_row, content_hash, run_job, task_key

CHECKPOINT_S = 10.0


class BatchInterrupted(KeyboardInterrupt):
    """Ctrl-C during :func:`run_batch`, after the finished rows were saved: how many of how many are kept."""

    def __init__(self, done: int, total: int):
        super().__init__(f"{done} of {total} tasks done")
        self.done, self.total = done, total


class _HashCache:
    """Content hashes of dataset files kept in ``out/hashes.json`` under (path, size, mtime): a rerun
    does not read every dataset again (the make/rsync rule: a file whose size and mtime are unchanged is
    taken as unchanged)."""

    def __init__(self, out: pathlib.Path | None):
        import json

        self.path = None if out is None else pathlib.Path(out) / "hashes.json"
        try:
            self.known = json.loads(self.path.read_text()) if self.path and self.path.exists() else {}
        except ValueError:
            self.known = {}
        self.changed = False

    def get(self, task: dict) -> str | None:
        """The input's content hash if the client knows it (a simulated seed, or a file unchanged since it was
        hashed); None for a folder or a new or changed file: a worker hashes it as it reads it."""
        import os

        if not task.get("path"):
            return content_hash(task)
        if os.path.isdir(task["path"]):
            return None
        st = os.stat(task["path"])
        name = os.path.abspath(task["path"])
        stamp = [st.st_size, st.st_mtime_ns]
        task["_stamp"] = stamp
        hit = self.known.get(name)
        if hit and hit[:2] == stamp:
            return hit[2]
        return None

    def put(self, task: dict, digest: str) -> None:
        """A worker's hash of a file, kept under the size and mtime seen before it was sent."""
        import os

        stamp = task.get("_stamp")
        if stamp is None or not digest or digest.startswith("unreadable:"):
            return
        self.known[os.path.abspath(task["path"])] = [*stamp, digest]
        self.changed = True

    def save(self) -> None:
        import json

        if self.path is not None and self.changed:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(json.dumps(self.known, indent=0) + "\n")


def _ident(task: dict) -> str:
    return task.get("path") or f"{task.get('scenario')}|{task.get('seed')}|{task.get('duration_s')}|{task.get('sim_overrides')}"


def group(todo: list[int], tasks: list[dict], workers: int) -> list[list[int]]:
    """The task indices in jobs of one input each: an input is read or simulated once per job.

    With fewer inputs than twice the workers, an input's tasks are split over several jobs (about
    ``2 * workers`` jobs in all), so that every worker has work; one worker gets one job per input.
    """
    import math

    by: dict[str, list[int]] = {}
    for i in todo:
        by.setdefault(_ident(tasks[i]), []).append(i)
    jobs = []
    for idx in by.values():
        k = 1 if workers <= 1 else min(len(idx), math.ceil(2 * workers * len(idx) / len(todo)))
        size = math.ceil(len(idx) / k)
        jobs.extend(idx[a:a + size] for a in range(0, len(idx), size))
    return jobs


def run_batch(tasks: list[dict], out: pathlib.Path | None = None, engine: Engine | None = None,
              force: bool = False, progress: Callable[[dict], None] | None = None) -> tuple[list[dict], int]:
    """Run the tasks (skipping those already in ``out``), return (rows in task order, how many were skipped).

    ``progress(row)`` is called as each task finishes (a skipped one too). Ctrl-C saves the finished
    rows and raises :class:`BatchInterrupted`; the same call later resumes from them.
    """
    from batch import output

    tasks = [dict(t) for t in tasks]
    contents: dict[str, str | None] = {}
    hashes = _HashCache(out)
    for t in tasks:
        ident = _ident(t)
        if ident not in contents:
            try:
                contents[ident] = hashes.get(t)
            except OSError:
                contents[ident] = None  # the worker that reads it says what is wrong, as its row's error
        t["key"] = None if contents[ident] is None else task_key(t, contents[ident])
        t["content"] = contents[ident]
    kept = output.read_rows(out) if out is not None else []
    done = {} if force else {r["task_key"]: r for r in kept if not r.get("error") and r.get("task_key")}
    done_of: dict[str, list[str]] = {}  # input -> keys of its rows: what a worker that hashes it may skip
    for key, r in done.items():
        done_of.setdefault(r.get("input"), []).append(key)
    rows: list[dict | None] = [None] * len(tasks)
    todo = []
    for i, t in enumerate(tasks):
        if t["key"] in done:
            rows[i] = done[t["key"]]
            if progress:
                progress(rows[i])
        else:
            if t["key"] is None:
                t["done_keys"] = done_of.get(t["input"], [])
            todo.append(i)
    skipped = [len(tasks) - len(todo)]
    keys = {t["key"] for t in tasks}
    # rows of other grids in the same folder stay (and those of an input a worker re-hashes, until it reports)
    others = [r for r in kept if r["task_key"] not in keys]

    cost = [0.0]  # the last save's time: checkpoints never take more than a tenth of the client's time

    def save():
        if out is not None:
            t = time.monotonic()
            got = {r["task_key"] for r in rows if r is not None}  # a re-hashed input's rows are not kept twice
            output.write_rows(out, [r for r in others if r["task_key"] not in got] + [r for r in rows if r is not None])
            hashes.save()
            cost[0] = time.monotonic() - t

    last = time.monotonic()
    own = engine is None
    engine = engine or Engine(workers=1)
    try:
        if own:
            engine.__enter__()
        jobs = group(todo, tasks, 1 if engine.kind == "serial" else engine.workers)
        for j, results in engine.imap_unordered(run_job, [[tasks[i] for i in job] for job in jobs]):
            if isinstance(results, BaseException):  # the worker itself failed (crashed, lost)
                from seatrial.cli import describe_error

                results = [dict(base_row(tasks[i]), error=f"{tasks[i]['input']}: worker failed: "
                                f"{describe_error(results)}") for i in jobs[j]]
            for i, result in zip(jobs[j], results):
                task = tasks[i]
                if task["key"] is None and result.get("content_sha256"):
                    hashes.put(task, result["content_sha256"])
                key = result.get("task_key") or task["key"]
                if result.get("skip") and key in done:  # the worker found this content's row in the table
                    result = done[key]
                    skipped[0] += 1
                else:
                    result.pop("skip", None)
                    result["task_key"] = key
                rows[i] = result
                if progress:
                    progress(result)
            if time.monotonic() - last > max(CHECKPOINT_S, 10 * cost[0]):
                save()
                last = time.monotonic()
    except KeyboardInterrupt:
        interrupted = True
    else:
        interrupted = False
    finally:
        if own:
            engine.__exit__(None, None, None)
        save()
    if interrupted:
        raise BatchInterrupted(sum(1 for r in rows if r is not None and not r.get("error")), len(tasks)) from None
    return [r for r in rows if r is not None], skipped[0]


__all__ = ["BatchInterrupted", "Engine", "EngineError", "group", "run_batch"]
