"""``seatrial allan``: Allan variance of a static IMU record and the paper's Table 1.

    seatrial allan static.mcap [--json] [-o DIR]

Prints Table 1 (static bias, sd, random walk, bias instability per axis);
with ``-o DIR`` writes ``allan.png`` (log-log Allan deviation with the fit),
``imu.toml`` (the ``[imu]`` table Method 2 takes as is:
``seatrial replay --method 2 --method2-config DIR/imu.toml``) and
``table1.json``.
"""

from __future__ import annotations

import argparse
import json
import math

from seatrial.commands._files import add_overwrite, refuse_folder

NAME = "allan"
ORDER = 40
HELP = "Allan variance of a static IMU record: the paper's Table 1, a plot and Method 2's noise config"
DESCRIPTION = (
    "Overlapping Allan deviation of each gyro and accelerometer axis of a static IMU record (the IMU at rest, "
    "e.g. `seatrial simulate --scenario static`), fitted with the IEEE 952 model: static bias, sd, angle/velocity "
    "random walk and bias instability per axis, as the paper's Table 1."
)

class MissingExtraError(Exception):
    """An optional dependency this command needs is not installed (the message says how to install it)."""


#: a record shorter than this cannot show the bias-instability floor
MIN_DURATION_S = 600.0


#: what -o DIR receives
OUTPUTS = ("allan.png", "imu.toml", "table1.json")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("path", nargs="+", help="a static IMU record (MCAP), or a rotated set as one record (hours of "
                                                "it): its files, a glob or its folder")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of the table")
    parser.add_argument("-o", "--output", metavar="DIR", default=None,
                        help="write allan.png, imu.toml (Method 2's config) and table1.json here")
    add_overwrite(parser, what="the allan.png, imu.toml and table1.json of an earlier run in DIR")


def _check_static(f_b, w_b, rate_hz: float, path: str) -> None:
    import numpy as np

    from nav.allan import AllanError

    n = max(1, int(rate_hz))
    m = (len(f_b) // n) * n
    f1 = f_b[:m].reshape(-1, n, 3).mean(axis=1)
    g = np.linalg.norm(f1, axis=1)
    w1 = w_b[:m].reshape(-1, n, 3).mean(axis=1)
    if np.std(g) > 0.05 or np.max(np.abs(w1 - w1.mean(axis=0))) > np.deg2rad(2.0):
        raise AllanError(f"{path}: the IMU is not at rest in this record (specific force or rate changes): "
                         "Allan variance needs a static record")


def run(args) -> int:
    import os

    import numpy as np

    from nav import allan
    from nav.dataset import load

    try:
        import allantools  # noqa: F401 - an extra: say how to install it before any work
    except ImportError:
        raise MissingExtraError(allan.INSTALL_HINT) from None
    if args.output:
        if os.path.exists(args.output) and not os.path.isdir(args.output):
            raise allan.AllanError(f"{args.output}: exists and is not a folder (-o names the folder to write into)")
        refuse_folder(args.output, args.overwrite, OUTPUTS)  # before the work, not after it
    from schemas.dataset_set import single

    args.path = single(args.path)
    trial = load(args.path, streams=("imu",))
    args.path = trial.path  # a set: the name it was given by
    imu = trial.streams["imu"]
    if len(imu) < 1000:
        raise allan.AllanError(f"{args.path}: no IMU record long enough for Allan variance ({len(imu)} samples)")
    t = imu.t_ns
    dt = np.diff(t).astype(float) * 1e-9
    rate = 1.0 / float(np.median(dt))
    # the span the samples cover: n samples at the rate are n / rate seconds (600 s at 100 Hz is 60,000 samples)
    duration = (int(t[-1]) - int(t[0])) * 1e-9 + 1.0 / rate
    if duration < MIN_DURATION_S * (1.0 - 1e-9):
        raise allan.AllanError(f"{args.path}: {duration:.0f} s of IMU data; Allan variance needs at least "
                               f"{MIN_DURATION_S:.0f} s (hours for the bias instability)")
    gaps = int(np.count_nonzero(dt > 1.5 / rate))
    w = np.asarray(imu["omega_ib_b"], float)
    f = np.asarray(imu["f_ib_b"], float)
    _check_static(f, w, rate, str(args.path))
    origin = trial.info.get("origin") or {}
    lat = math.radians(origin["lat_deg"]) if "lat_deg" in origin else None
    table = allan.table1(w, f, rate, lat_rad=lat, height_m=float(origin.get("height_m", 0.0)))
    name = os.path.basename(str(args.path))
    snippet = allan.config_snippet(table, name)
    result = {
        "dataset": str(args.path),
        "rate_hz": rate,
        "duration_s": duration,
        "gaps": gaps,
        "gyro": table["gyro"],
        "accel": table["accel"],
        "config_toml": snippet,
    }
    if args.output:
        os.makedirs(args.output, exist_ok=True)
        png = os.path.join(args.output, "allan.png")
        allan.plot(table, png, f"{name}: {duration / 3600:.1f} h at {rate:.0f} Hz")
        with open(os.path.join(args.output, "imu.toml"), "w", encoding="utf-8") as fh:
            fh.write(snippet)
        with open(os.path.join(args.output, "table1.json"), "w", encoding="utf-8") as fh:
            json.dump({k: v for k, v in result.items() if k != "config_toml"}, fh, indent=2)
        result["outputs"] = {"plot": png, "config": os.path.join(args.output, "imu.toml"),
                             "table": os.path.join(args.output, "table1.json")}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    _print_table(result)
    if args.output:
        print(f"wrote {result['outputs']['plot']}, {result['outputs']['config']}, {result['outputs']['table']}")
    else:
        print("\nMethod 2 config (seatrial replay --method2-config FILE):\n")
        print(snippet)
    return 0


ROWS = [
    ("gyro", "static_bias_deg_s", "gyro static bias", "deg/s", "{:+.4f}"),
    ("gyro", "sd_deg_s", "gyro sd", "deg/s", "{:.4f}"),
    ("gyro", "random_walk_deg_rth", "angle random walk", "deg/sqrt(h)", "{:.3f}"),
    ("gyro", "bias_instability_deg_h", "gyro bias instability", "deg/h", "{:.2f}"),
    ("accel", "static_bias_mps2", "accel static bias", "m/s^2", "{:+.4f}"),
    ("accel", "sd_mps2", "accel sd", "m/s^2", "{:.4f}"),
    ("accel", "random_walk_mps_rth", "velocity random walk", "m/s/sqrt(h)", "{:.4f}"),
    ("accel", "bias_instability_mps2", "accel bias instability", "m/s^2", "{:.5f}"),
]


def _print_table(result: dict) -> None:
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"Table 1 from {result['dataset']}: {result['duration_s'] / 3600:.2f} h at "
                        f"{result['rate_hz']:.0f} Hz" + (f", {result['gaps']} gaps" if result["gaps"] else ""))
    for col in ("", "unit", "x", "y", "z"):
        table.add_column(col, justify="left" if col in ("", "unit") else "right")
    for sensor, key, label, unit, fmt in ROWS:
        table.add_row(label, unit, *(fmt.format(v) for v in result[sensor][key]))
    Console().print(table)
