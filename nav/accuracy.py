"""Accuracy over seeds: simulate a scenario per seed, replay it with presets, and summarize.

    run_seed(scenario, seed, presets, duration_s=None, overrides=None) -> list of rows
    run_seeds(scenario, seeds, presets, workers=1, ...) -> list of rows (sorted)
    summarize(rows) -> {"presets": {P: {"method1"|"method2": {...}}}}

Each seed's trial is simulated in memory (:meth:`sim.SimResult.as_trial`, no
file) and replayed once per preset with both methods (:func:`nav.replay.replay`,
GNSS cut at the trial's marked outage start, truth as the reference). A row
is one (seed, preset, method) with the replay's metrics plus the roll and
pitch difference to the FOG (the paper's reference for them) and the max
difference between the method's heading and the true course over ground
(``max_heading_course_difference_deg``: the quantity of the paper's Figure 8,
"the difference between the IMU direction and the GNSS true direction",
which holds the slip and drift angles besides the heading error; the
paper's 15 deg for Method 1 is that figure, while its 11.1 deg for Method 2
is against the gyrocompass, i.e. a heading error).

Seeds run on the batch room's engine (:mod:`batch.engine`: a process pool,
or Dask) when ``workers > 1`` or an ``imap`` is given; each seed is computed
alone from its own seed, and the rows are sorted by seed, preset and method,
so the numbers do not depend on the worker count.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence

import numpy as np

METHOD_NAMES = ("method1", "method2")

#: the per-seed metrics a row keeps (from nav.evaluate, plus the FOG differences)
ROW_METRICS = (
    "max_horizontal_error_m", "final_horizontal_error_m", "p95_horizontal_error_m", "max_heading_error_deg",
    "speed_error_sd_mps", "dvl_speed_error_sd_mps", "max_roll_error_deg", "max_pitch_error_deg",
    "max_roll_fog_difference_deg", "max_pitch_fog_difference_deg", "max_heading_course_difference_deg",
)

#: the paper's figures (sections 4.2 and 4.3): Method 1's final error is hypot(873, -357) m
PAPER = {
    "method1": {"max_horizontal_error_m": 943.0, "final_horizontal_error_m": 943.0,
                "max_heading_course_difference_deg": 15.0, "speed_error_sd_mps": 0.09, "dvl_speed_error_sd_mps": 0.11},
    "method2": {"max_horizontal_error_m": 579.0, "final_horizontal_error_m": 579.0, "max_heading_error_deg": 11.1,
                "max_roll_fog_difference_deg": 1.1, "max_pitch_fog_difference_deg": 0.69},
}


def parse_seeds(spec: str) -> list[int]:
    """Seeds from "1-20", "3", "1,4,7-9"; ValueError on anything else."""
    out: list[int] = []
    for part in str(spec).split(","):
        part = part.strip()
        lo, sep, hi = part.partition("-")
        try:
            a = int(lo)
            b = int(hi) if sep else a
        except ValueError:
            raise ValueError(f"--seeds {spec!r}: give seeds like 1-20 or 1,4,7-9") from None
        if a < 0 or b < a:
            raise ValueError(f"--seeds {spec!r}: give non-negative seeds, low-high with low <= high")
        out.extend(s for s in range(a, b + 1) if s not in out)
    if not out:
        raise ValueError(f"--seeds {spec!r}: no seed given")
    return out


def _fog_difference(trace, trial, outage_start_ns: int, axis: str) -> float | None:
    key = f"solution/{axis}_rad"
    att = trial.attitude_ref
    if key not in trace or len(att) < 2:
        return None
    s = trace[key]
    k = (s.t_ns >= outage_start_ns) & (s.t_ns >= att.t_ns[0]) & (s.t_ns <= att.t_ns[-1])
    if not k.any():
        return None
    ref = np.interp(s.t_ns[k], att.t_ns, np.asarray(att[f"{axis}_rad"], float))
    d = np.angle(np.exp(1j * (np.asarray(s.values[k], float) - ref)))
    return float(np.max(np.abs(d)) * 180.0 / np.pi)


def _course_difference(trace, trial, outage_start_ns: int, min_speed_mps: float = 1.0) -> float | None:
    truth = trial.truth
    if "solution/heading_rad" not in trace or len(truth) < 2:
        return None
    s = trace["solution/heading_rad"]
    k = (s.t_ns >= outage_start_ns) & (s.t_ns >= truth.t_ns[0]) & (s.t_ns <= truth.t_ns[-1])
    v = np.asarray(truth["v_n"], float)
    moving = np.hypot(v[:, 0], v[:, 1]) >= min_speed_mps
    if not k.any() or moving.sum() < 2:
        return None
    course = np.interp(s.t_ns[k], truth.t_ns[moving], np.unwrap(np.arctan2(v[moving, 1], v[moving, 0])))
    d = np.angle(np.exp(1j * (np.asarray(s.values[k], float) - course)))
    return float(np.max(np.abs(d)) * 180.0 / np.pi)


def run_seed(scenario: str, seed: int, presets: Sequence[str], duration_s: float | None = None,
             overrides: dict | None = None) -> list[dict]:
    """Simulate one seed in memory and replay it with every preset; one row per (preset, method)."""
    import sim
    from nav.presets import load_preset
    from nav.replay import replay

    result = sim.simulate(scenario, seed=seed, duration_s=duration_s, overrides=overrides)
    trial = result.as_trial()
    rows = []
    for preset in presets:
        config = load_preset(preset)
        _, traces, summary = replay(trial, METHOD_NAMES, config=config)
        for method in METHOD_NAMES:
            m = summary["methods"][method]
            row = {"seed": int(seed), "preset": preset, "method": method}
            for key in ROW_METRICS:
                v = m.get(key)
                row[key] = None if v is None else float(v)
            for axis in ("roll", "pitch"):
                row[f"max_{axis}_fog_difference_deg"] = _fog_difference(traces[method], trial,
                                                                        summary["outage_start_ns"], axis)
            row["max_heading_course_difference_deg"] = _course_difference(traces[method], trial,
                                                                          summary["outage_start_ns"])
            rows.append(row)
    return rows


def _seed_job(job: tuple) -> list[dict]:
    """:func:`run_seed` of one ``(scenario, seed, presets, duration_s, overrides)``: a task for an engine."""
    return run_seed(*job)


def run_seeds(scenario: str, seeds: Iterable[int], presets: Sequence[str], workers: int = 1,
              duration_s: float | None = None, overrides: dict | None = None,
              progress: Callable[[int], None] | None = None,
              imap: Callable[[Callable, list], Iterable[tuple[int, object]]] | None = None) -> list[dict]:
    """Every seed through :func:`run_seed`; rows sorted by seed, preset, method.

    ``imap(fn, items)`` runs the seeds' tasks and yields ``(index, result or
    exception)`` as each finishes (:meth:`batch.engine.Engine.imap_unordered`,
    the batch room's engine: a process pool or Dask); without it, with
    ``workers > 1``, a local pool of the batch engine; else one after the
    other here. ``progress(seed)`` is called as each seed finishes.
    """
    seeds = list(seeds)
    presets = list(presets)
    jobs = [(scenario, s, presets, duration_s, overrides) for s in seeds]
    rows: list[dict] = []
    if imap is None and workers > 1 and len(seeds) > 1:
        from batch.engine import Engine

        with Engine(workers=min(workers, len(seeds))) as engine:
            return run_seeds(scenario, seeds, presets, workers, duration_s, overrides, progress,
                             imap=engine.imap_unordered)
    if imap is None:
        results = ((i, _seed_job(job)) for i, job in enumerate(jobs))
    else:
        results = imap(_seed_job, jobs)
    for i, result in results:
        if isinstance(result, BaseException):
            raise result
        rows.extend(result)
        if progress:
            progress(seeds[i])
    order = {p: i for i, p in enumerate(presets)}
    rows.sort(key=lambda r: (r["seed"], order[r["preset"]], r["method"]))
    return rows


def _stat(values: list, how: str) -> float | None:
    v = np.asarray([x for x in values if x is not None], dtype=float)
    if not len(v):
        return None
    if how == "median":
        return float(np.median(v))
    if how == "p90":
        return float(np.percentile(v, 90))
    return float(np.max(v))


def summarize(rows: list[dict]) -> dict:
    """``{"presets": {P: {method: {median/p90/worst ..., "seeds": [...]}}}}`` (the --json object)."""
    out: dict = {"presets": {}}
    for row in rows:
        out["presets"].setdefault(row["preset"], {}).setdefault(row["method"], [])
    for preset, methods in out["presets"].items():
        for method in list(methods):
            sel = [r for r in rows if r["preset"] == preset and r["method"] == method]
            col = lambda k: [r[k] for r in sel]  # noqa: E731
            methods[method] = {
                "median_max_horizontal_error_m": _stat(col("max_horizontal_error_m"), "median"),
                "p90_max_horizontal_error_m": _stat(col("max_horizontal_error_m"), "p90"),
                "worst_max_horizontal_error_m": _stat(col("max_horizontal_error_m"), "worst"),
                "median_final_horizontal_error_m": _stat(col("final_horizontal_error_m"), "median"),
                "median_p95_horizontal_error_m": _stat(col("p95_horizontal_error_m"), "median"),
                "worst_p95_horizontal_error_m": _stat(col("p95_horizontal_error_m"), "worst"),
                "median_max_heading_error_deg": _stat(col("max_heading_error_deg"), "median"),
                "seeds": [r["seed"] for r in sel],
            }
    return out


def statistics(rows: list[dict], preset: str, method: str, key: str) -> tuple:
    """(median, p90, worst) over seeds of one row metric."""
    sel = [r[key] for r in rows if r["preset"] == preset and r["method"] == method]
    return _stat(sel, "median"), _stat(sel, "p90"), _stat(sel, "worst")


__all__ = ["METHOD_NAMES", "PAPER", "ROW_METRICS", "parse_seeds", "run_seed", "run_seeds", "statistics", "summarize"]
