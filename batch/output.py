"""The batch's output folder: ``results.parquet`` (a row per task), ``summary.md`` and ``errors.png``.

    read_rows(dir) -> [row, ...]       (empty without a table)
    write_rows(dir, rows)              (atomic: a temporary file renamed over the table)
    write_summary(dir, rows, swept) / write_figure(dir, rows, swept)
"""

from __future__ import annotations

import json
import os
import pathlib

TABLE = "results.parquet"
SUMMARY = "summary.md"
FIGURE = "errors.png"
#: the metric the summary and the figure show, per method
HEADLINE = ("max_horizontal_error_m", "final_horizontal_error_m", "max_heading_error_deg")


def _pyarrow():
    from schemas.tabular import _pyarrow as load

    return load()


def read_rows(out: pathlib.Path) -> list[dict]:
    path = pathlib.Path(out) / TABLE
    if not path.exists():
        return []
    _, pq = _pyarrow()
    try:
        return pq.read_table(str(path)).to_pylist()
    except Exception as exc:  # noqa: BLE001 - an unreadable table is refused, never overwritten
        raise ValueError(f"{path}: not a readable results table ({exc}); move it away or pick another -o") from None


def _column(pa, values: list):
    """One typed column: numbers as float64 (ints kept when all are), booleans, else strings (JSON for the rest)."""
    present = [v for v in values if v is not None]
    if present and all(isinstance(v, bool) for v in present):
        return pa.array(values, pa.bool_())
    if present and all(isinstance(v, int) and not isinstance(v, bool) for v in present):
        return pa.array(values, pa.int64())
    if present and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in present):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else v if isinstance(v, str) else json.dumps(v) for v in values], pa.string())


def write_rows(out: pathlib.Path, rows: list[dict]) -> pathlib.Path:
    pa, pq = _pyarrow()
    columns: list[str] = []
    for r in rows:
        columns.extend(k for k in r if k not in columns)
    table = pa.table({c: _column(pa, [r.get(c) for r in rows]) for c in columns})
    path = pathlib.Path(out) / TABLE
    tmp = path.with_suffix(".parquet.tmp")
    pq.write_table(table, str(tmp))
    os.replace(tmp, path)
    return path


def _stats(values: list) -> tuple:
    import numpy as np

    v = np.asarray([x for x in values if isinstance(x, (int, float)) and x is not None], float)
    if not len(v):
        return None, None, None, 0
    return float(np.median(v)), float(np.percentile(v, 90)), float(np.max(v)), len(v)


def _dims(swept: dict[str, list]) -> list[tuple[str, str, list]]:
    """(label, row column, values) per swept dimension; one dimension 'all' when nothing is swept."""
    dims = [(k, "preset" if k == "preset" else f"set.{k}", v) for k, v in swept.items() if len(v) > 1]
    return dims or [("all tasks", None, [None])]


def _applies(label: str, method: str) -> bool:
    """A method's parameter is shown for that method only (the preset and 'all tasks' for every method)."""
    head = label.partition(".")[0]
    return not head.startswith("method") or head == method


def _select(rows, col, value):
    if col is None:
        return rows
    return [r for r in rows if r.get(col) == (json.dumps(value) if isinstance(value, (list, dict)) else value)]


def write_summary(out: pathlib.Path, rows: list[dict], swept: dict[str, list], methods: list[str],
                  skipped: int = 0) -> pathlib.Path:
    failed = [r for r in rows if r.get("error")]
    lines = ["# seatrial batch", "",
             f"{len(rows)} tasks: {len(rows) - len(failed)} done, {len(failed)} failed"
             + (f", {skipped} taken from an earlier run (same content, parameters and version)" if skipped else "")
             + f"; seatrial {rows[0]['seatrial_version'] if rows else '?'}.", ""]
    ok = [r for r in rows if not r.get("error")]
    for label, col, values in _dims(swept):
        lines += [f"## {label}", "", "| value | method | metric | tasks | median | p90 | worst |",
                  "| --- | --- | --- | ---: | ---: | ---: | ---: |"]
        for value in values:
            sel = _select(ok, col, value)
            for m in methods:
                if not _applies(label, m):
                    continue
                for metric in HEADLINE:
                    med, p90, worst, n = _stats([r.get(f"{m}.{metric}") for r in sel])
                    if n:
                        lines.append(f"| {'' if value is None else value} | {m} | {metric} | {n} | "
                                     f"{med:.2f} | {p90:.2f} | {worst:.2f} |")
        lines.append("")
    if failed:
        lines += ["## failed tasks", ""] + [f"- `{r['input']}` ({r['preset']}, {r['params']}): {r['error']}"
                                            for r in failed] + [""]
    path = pathlib.Path(out) / SUMMARY
    path.write_text("\n".join(lines))
    return path


def write_figure(out: pathlib.Path, rows: list[dict], swept: dict[str, list], methods: list[str]) -> pathlib.Path:
    """Box plots of each method's max horizontal error per value of each swept parameter (dots: tasks)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if not r.get("error")]
    dims = _dims(swept)
    fig, axes = plt.subplots(len(dims), len(methods), figsize=(5.5 * len(methods), 3.8 * len(dims)), squeeze=False)
    rng = np.random.default_rng(0)  # jitter of the dots only
    for i, (label, col, values) in enumerate(dims):
        for j, m in enumerate(methods):
            ax = axes[i][j]
            if not _applies(label, m):
                ax.set_axis_off()
                ax.text(0.5, 0.5, f"{label}:\nnot a {m} parameter", ha="center", va="center", fontsize=9,
                        color="0.5", transform=ax.transAxes)
                continue
            data = [np.array([r[f"{m}.max_horizontal_error_m"] for r in _select(ok, col, v)
                              if r.get(f"{m}.max_horizontal_error_m") is not None], float) for v in values]
            pos = np.arange(1, len(values) + 1)
            ax.boxplot([d if len(d) else [np.nan] for d in data], positions=pos, widths=0.5, showfliers=False)
            for x, d in zip(pos, data):
                ax.plot(x + rng.uniform(-0.1, 0.1, len(d)), d, "o", ms=3, alpha=0.6, color="tab:blue")
            ax.set_xticks(pos, ["" if v is None else str(v) for v in values], fontsize=8)
            ax.set_xlabel(label, fontsize=9)
            ax.set_ylabel("max horizontal error (m)", fontsize=9)
            ax.set_title(m.replace("method", "Method "), fontsize=10)
            ax.grid(axis="y", alpha=0.3)
            ax.set_ylim(bottom=0)
    n_fail = len(rows) - len(ok)
    fig.suptitle(f"max horizontal error over the outage, {len(ok)} tasks" + (f" ({n_fail} failed, left out)" if n_fail else "")
                 + "\nbox: quartiles, whiskers 1.5 IQR; dots: tasks", fontsize=10)
    fig.tight_layout()
    path = pathlib.Path(out) / FIGURE
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


__all__ = ["FIGURE", "SUMMARY", "TABLE", "read_rows", "write_figure", "write_rows", "write_summary"]
