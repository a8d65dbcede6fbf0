"""The results table a person reads: this run's figures next to the paper's.

Used by the recording (``/summary``) and by ``report.md``. Only formats what
the replay summary holds; computes nothing.
"""

from __future__ import annotations

import math
from datetime import datetime, timezone
from typing import Any

from viz.layout import method_sort_key, method_title

#: the paper's results (Fukuda et al. 2021, section 4, 1 h GNSS-denied in Tokyo Bay)
PAPER = {
    "method1_max_horizontal_error_m": 943.0,
    "method2_max_horizontal_error_m": 579.0,
    "method2_heading_corrected_max_horizontal_error_m": 170.0,
    "speed_kf_error_sd_mps": 0.09,
    "dvl_speed_error_sd_mps": 0.11,
    "outage_s": 3600.0,
}


def paper_max_error(method: str) -> tuple[float | None, str]:
    """The paper's max horizontal error for a method of ours, and what the paper's row was."""
    if "heading" in method:
        return PAPER["method2_heading_corrected_max_horizontal_error_m"], "Method 2, heading bias corrected in post-processing"
    if method.startswith("method1"):
        return PAPER["method1_max_horizontal_error_m"], "Method 1"
    if method.startswith("method2"):
        return PAPER["method2_max_horizontal_error_m"], "Method 2"
    return None, ""


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None:
        return "-"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return "-"
        return f"{value:.{digits}f}" if isinstance(value, float) else str(value)
    return str(value)


def _utc(t_ns: int | None) -> str:
    if t_ns is None:
        return "-"
    return datetime.fromtimestamp(t_ns / 1e9, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S UTC")


def results_markdown(summary: dict[str, Any], missing: list[str] | None = None) -> str:
    """Markdown: the run's header, then one narrow table (a row per figure, a column per method)."""
    methods: dict[str, dict] = summary.get("methods") or {}
    names = sorted(methods, key=method_sort_key)
    missing = [m for m in (missing or []) if m not in methods]
    outage_s = summary.get("outage_s")
    lines = [
        f"**Dataset** `{summary.get('dataset', '-')}`  ",
        f"**Reference** {summary.get('reference', '-')}  ",
        f"**GNSS outage** from {_utc(summary.get('outage_start_ns'))}, "
        f"{_fmt(None if outage_s is None else outage_s / 60.0)} min (paper: 60 min)",
        "",
    ]
    if not names:
        lines.append("No method was run.")
        return "\n".join(lines) + "\n"
    cols = names + missing
    head = "| | " + " | ".join(method_title(n) for n in cols) + " |"
    rule = "|---|" + "---:|" * len(cols)

    def row(label: str, key: str | None = None, digits: int = 1, values: list[str] | None = None) -> str:
        if values is None:
            values = [_fmt(methods[n].get(key), digits) if n in methods else "not run" for n in cols]
        return f"| {label} | " + " | ".join(values) + " |"

    lines += ["### Horizontal position error over the outage", "", head, rule,
              row("max (m)", "max_horizontal_error_m"),
              row("paper, 1 h (m)", values=[_fmt(paper_max_error(n)[0], 0) for n in cols]),
              row("final (m)", "final_horizontal_error_m"),
              row("95 % (m)", "p95_horizontal_error_m"),
              row("final north (m)", "final_north_error_m"),
              row("final east (m)", "final_east_error_m"),
              row("max heading error (deg)", "max_heading_error_deg", 2),
              "",
              f"Paper: Method 2 with the heading bias corrected in post-processing reached "
              f"{PAPER['method2_heading_corrected_max_horizontal_error_m']:.0f} m.",
              "", "### Speed error (sd against the reference)", "", head, rule,
              row("this run (m/s)", "speed_error_sd_mps", 3),
              row("paper (m/s)", values=[_fmt(PAPER["speed_kf_error_sd_mps"], 2) if n.startswith("method1") else "-"
                                         for n in cols]),
              row("DVL alone (m/s)", "dvl_speed_error_sd_mps", 3),
              "", f"Paper: speed KF {PAPER['speed_kf_error_sd_mps']:.2f} m/s against DVL alone "
                  f"{PAPER['dvl_speed_error_sd_mps']:.2f} m/s."]
    shown = {"max_horizontal_error_m", "final_horizontal_error_m", "p95_horizontal_error_m",
             "final_north_error_m", "final_east_error_m", "max_heading_error_deg",
             "speed_error_sd_mps", "dvl_speed_error_sd_mps"}
    extras = sorted({k for n in names for k, v in methods[n].items()
                     if k not in shown and (v is None or isinstance(v, (int, float, str, bool)))})
    if extras:
        lines += ["", "### Other figures", "", head, rule]
        lines += [row(metric_label(key), key, 3) for key in extras]
    return "\n".join(lines) + "\n"


#: unit suffixes of the summary keys (longest first) and how a person reads them
_UNIT_SUFFIXES = (("_deg_s", "deg/s"), ("_deg_h", "deg/h"), ("_rad_s", "rad/s"), ("_mps", "m/s"),
                  ("_m_s", "m/s"), ("_deg", "deg"), ("_rad", "rad"), ("_hz", "Hz"), ("_c", "°C"),
                  ("_m", "m"), ("_s", "s"))


def metric_label(key: str) -> str:
    """A summary key as a row label with its unit: ``gyro_bias_z_at_outage_deg_h`` -> ``gyro bias z at outage (deg/h)``."""
    for suffix, unit in _UNIT_SUFFIXES:
        if key.endswith(suffix) and len(key) > len(suffix):
            return f"{key[: -len(suffix)].replace('_', ' ')} ({unit})"
    return key.replace("_", " ")


def card_markdown(card: dict[str, Any]) -> str:
    """The dataset card (schemas/card.py) as a two-column markdown table; "" without a card."""
    import json

    from schemas.card import flatten

    flat = flatten(card or {})
    if not flat:
        return ""
    rows = ["| | |", "|---|---|"]
    for k, v in flat.items():
        text = v if isinstance(v, str) else json.dumps(v)
        rows.append(f"| {k} | {str(text).replace('|', '/')} |")
    return "\n".join(rows)


def annotations_markdown(annotations, t0_ns: int | None = None) -> str:
    """The trial's annotations (start UTC, minutes from t0, length, label, text) as a markdown table."""
    if not annotations:
        return ""
    rows = ["| start (UTC) | min | length (s) | label | text |", "|---|---:|---:|---|---|"]
    for a in sorted(annotations, key=lambda a: a.start_ns):
        minutes = "" if t0_ns is None else f"{(a.start_ns - t0_ns) / 60e9:+.1f}"
        length = "" if a.end_ns <= a.start_ns else f"{(a.end_ns - a.start_ns) / 1e9:.1f}"
        rows.append(f"| {_utc(a.start_ns)} | {minutes} | {length} | {a.label} | {a.text.replace('|', '/')} |")
    return "\n".join(rows)
