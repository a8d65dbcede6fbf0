"""Where the tasks run: a local process pool, a Dask LocalCluster, or a running Dask cluster.

    with Engine(workers=None, cluster=None, scheduler=None) as engine:
        for index, result in engine.imap_unordered(fn, items): ...

- neither ``cluster`` nor ``scheduler``: a ``concurrent.futures`` process
  pool of ``workers`` processes (default all cores; spawned, one BLAS/numba
  thread each); ``workers=1`` runs in this process.
- ``cluster="local:N"``: a ``dask.distributed.LocalCluster`` of N worker
  processes, one thread each, started and stopped here.
- ``scheduler="tcp://HOST:PORT"``: a running Dask cluster; its workers must
  have seatrial importable and see the dataset paths.

``fn`` and the items must pickle; each ``fn(item)`` runs alone and returns
a small result (metrics, never a trace), so the scheduler never holds a
trial. ``imap_unordered`` yields ``(index, result)`` as tasks finish; a task
whose worker failed (a crash, a lost worker) yields ``(index, exception)``
and the others go on. Only this module imports Dask.
"""

from __future__ import annotations

import os
import re
from collections.abc import Callable, Iterator, Sequence

#: one thread per worker: the pool is the parallelism (BLAS/numba threads would fight over the cores)
WORKER_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMBA_NUM_THREADS")


class EngineError(ValueError):
    """The engine cannot be started as asked (Dask missing, bad --cluster, scheduler unreachable)."""


def _dask():
    try:
        import distributed
    except ImportError:
        raise EngineError('--cluster/--scheduler need Dask: pip install "seatrial[batch]" '
                          '(or pip install "dask[distributed]")') from None
    return distributed


def parse_cluster(spec: str) -> int:
    """``"local:N"`` -> N; EngineError on anything else."""
    m = re.fullmatch(r"local:(\d+)", str(spec).strip())
    if not m or int(m.group(1)) < 1:
        raise EngineError(f"--cluster {spec!r}: give local:N with N >= 1 worker processes")
    return int(m.group(1))


class Engine:
    """A context manager over one of the three executors (see the module docstring)."""

    def __init__(self, workers: int | None = None, cluster: str | None = None, scheduler: str | None = None):
        if cluster and scheduler:
            raise EngineError("give --cluster or --scheduler, not both")
        self.workers = workers if workers is not None else (os.cpu_count() or 1)
        if self.workers < 1:
            raise EngineError(f"--workers must be at least 1, got {self.workers}")
        self.cluster_spec, self.scheduler = cluster, scheduler
        self._pool = self._client = self._cluster = None
        self._saved_env: dict | None = None
        if cluster or scheduler:
            _dask()  # refused before any work
            if cluster:
                self.workers = parse_cluster(cluster)
            if scheduler and not re.fullmatch(r"(tcp|tls|inproc|ucx)://\S+", scheduler):
                raise EngineError(f"--scheduler {scheduler!r}: give an address like tcp://127.0.0.1:8786")

    @property
    def kind(self) -> str:
        return "scheduler" if self.scheduler else "cluster" if self.cluster_spec else (
            "pool" if self.workers > 1 else "serial")

    def __enter__(self) -> Engine:
        self._saved_env = {v: os.environ.get(v) for v in WORKER_ENV}
        for v in WORKER_ENV:  # read by the workers when they start, before numpy/numba load
            os.environ.setdefault(v, "1")
        if self.kind == "pool":
            import multiprocessing
            from concurrent.futures import ProcessPoolExecutor

            self._pool = ProcessPoolExecutor(max_workers=self.workers,
                                             mp_context=multiprocessing.get_context("spawn"))
        elif self.kind in ("cluster", "scheduler"):
            distributed = _dask()
            try:
                if self.kind == "cluster":
                    self._cluster = distributed.LocalCluster(
                        n_workers=self.workers, threads_per_worker=1, processes=True,
                        dashboard_address=None, host="127.0.0.1", silence_logs=40)
                    self._client = distributed.Client(self._cluster)
                else:
                    self._client = distributed.Client(self.scheduler, timeout=10)
            except OSError as exc:
                self.__exit__(None, None, None)
                raise EngineError(f"{self.scheduler or 'local cluster'}: cannot connect ({exc})") from None
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
        if self._client is not None:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._pool = self._client = self._cluster = None
        for v, old in (self._saved_env or {}).items():
            if old is None:
                os.environ.pop(v, None)
            else:
                os.environ[v] = old

    def imap_unordered(self, fn: Callable, items: Sequence) -> Iterator[tuple[int, object]]:
        """``(index, fn(items[index]))`` as each finishes; an exception in place of a result for a failed worker."""
        items = list(items)
        if self.kind == "serial":
            for i, item in enumerate(items):
                try:
                    yield i, fn(item)
                except Exception as exc:  # noqa: BLE001 - one task's failure is its own row
                    yield i, exc
            return
        if self._pool is not None:
            from concurrent.futures import as_completed

            futures = {self._pool.submit(fn, item): i for i, item in enumerate(items)}
            for fut in as_completed(futures):
                i = futures.pop(fut)
                exc = fut.exception()
                yield i, (exc if exc is not None else fut.result())
            return
        distributed = _dask()
        futures = {self._client.submit(fn, item, pure=False): i for i, item in enumerate(items)}
        for fut in distributed.as_completed(list(futures)):
            i = futures.pop(fut)
            if fut.status == "finished":
                result = fut.result()
            else:
                result = fut.exception()
            fut.release()  # the scheduler forgets the result once it is here
            yield i, result

    def run_on_workers(self, fn: Callable) -> dict:
        """``fn()`` on every worker process (Dask only): {worker address: result}."""
        if self._client is None:
            raise EngineError("run_on_workers needs a Dask cluster")
        return self._client.run(fn)


__all__ = ["Engine", "EngineError", "WORKER_ENV", "parse_cluster"]
