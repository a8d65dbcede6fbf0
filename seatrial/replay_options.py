"""The replay options, defined once: `replay`, `view`, `report` and `demo` take the same ones.

    add_replay_options(parser, default_method="1")   # --method, --outage-start, Method 1 and 2 groups
    method_configs(args, names)                      # {"method1": {...}, "method2": {...}} from the options

``--method`` and ``--outage-start`` are left out where the command fixes them
(``demo`` runs both methods on the outage the simulator marks).
"""

from __future__ import annotations

import argparse
import json

METHOD_CHOICES = ["1", "2", "both", "method1", "method2"]


def add_replay_options(parser: argparse.ArgumentParser, default_method: str | None = "1", *,
                       outage_start: bool = True) -> None:
    """Add the shared options; ``default_method=None`` leaves ``--method`` out."""
    if default_method is not None:
        parser.add_argument("--method", default=default_method, choices=METHOD_CHOICES,
                            help=f"which method(s) to run (default {default_method})")
    if outage_start:
        parser.add_argument("--outage-start", metavar="X", default=None,
                            help="GNSS outage start: seconds from the trial start (900, 15min) or a UTC time "
                                 "(2020-10-28T01:10:00Z); default the trial's marked start")
    parser.add_argument("--preset", metavar="NAME", default=None,
                        help="start from a preset of both methods' settings (nav/presets: paper, default, aided); "
                             "the options below change it")
    m1 = parser.add_argument_group("Method 1 (yaw-rate gyro and DVL dead reckoning)")
    m1.add_argument("--no-slip", action="store_true", help="Method 1 without the slip-angle correction")
    m1.add_argument("--drift", choices=["auto", "model", "dvl"], default=None,
                    help="Method 1 direction of motion: heading + the ship's slip and current model where the "
                         "GNSS leg supports it, else + the DVL's drift angle (auto, default); the ship model "
                         "always (model, the paper's); or the DVL's measured drift angle (dvl)")
    m1.add_argument("--m1", metavar="KEY=VALUE", action="append", default=[],
                    help="set any Method 1 config key (docs/nav.md), e.g. --m1 dzupt_average=window; repeatable")
    m2 = parser.add_argument_group("Method 2 (INS/DVL error-state EKF)")
    m2.add_argument("--heading-aid", choices=["none", "gyrocompass"], default=None,
                    help="Method 2: use the gyrocompass heading as a measurement, its bias estimated while "
                         "GNSS is up (default none, the paper's MEMS IMU + DVL)")
    m2.add_argument("--smooth", action="store_true",
                    help="Method 2: post-process with a Rauch-Tung-Striebel smoother")
    m2.add_argument("--roll-pitch", choices=["ekf", "complementary"], default=None,
                    help="Method 2 roll and pitch: the EKF's own (default) or aided by the complementary "
                         "filter (accelerometer gain 0.01, as the paper)")
    m2.add_argument("--method2-config", metavar="FILE.toml", default=None,
                    help="Method 2 settings; the [imu] snippet `seatrial allan` writes is taken as is")


def method1_config(args) -> dict:
    """Method 1's config overrides from the options (nav.method1.DEFAULTS keys)."""
    cfg: dict = {}
    for item in getattr(args, "m1", None) or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--m1 {item!r}: give KEY=VALUE")
        try:
            cfg[key.strip()] = json.loads(value)
        except json.JSONDecodeError:
            cfg[key.strip()] = value
    if getattr(args, "no_slip", False):
        cfg["slip"] = False
    if getattr(args, "drift", None):
        cfg["drift"] = args.drift
    return cfg


def method2_config(args) -> dict:
    """Method 2's config from its options (nav.method2.Method2Config fields)."""
    cfg: dict = {}
    path = getattr(args, "method2_config", None)
    if path:
        import tomllib

        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"{path}: not a valid TOML file ({exc})") from None
        cfg.update(data.pop("method2", {}))
        cfg.update(data)
    if getattr(args, "heading_aid", None):
        cfg["heading_aid"] = args.heading_aid
    if getattr(args, "smooth", False):
        cfg["smooth"] = True
    if getattr(args, "roll_pitch", None):
        cfg["roll_pitch"] = args.roll_pitch
    return cfg


#: options that only one method reads: (attribute, option, method)
_METHOD_OPTIONS = (("no_slip", "--no-slip", "method1"), ("drift", "--drift", "method1"), ("m1", "--m1", "method1"),
                   ("heading_aid", "--heading-aid", "method2"), ("smooth", "--smooth", "method2"),
                   ("roll_pitch", "--roll-pitch", "method2"), ("method2_config", "--method2-config", "method2"))


def check_method_options(args, names) -> None:
    """Refuse a method's option when that method is not run (``--method 1 --heading-aid gyrocompass``)."""
    for attr, option, method in _METHOD_OPTIONS:
        value = getattr(args, attr, None)
        if value and value != "none" and method not in names:
            raise ValueError(f"{option} is a Method {method[-1]} option, and Method {method[-1]} is not run: "
                             f"add --method {method[-1]} or --method both")


def method_configs(args, names) -> dict[str, dict]:
    """{method: config} for the methods in ``names``, after :func:`check_method_options`."""
    if args is None:
        return {n: {} for n in names}
    check_method_options(args, names)
    preset: dict = {}
    if getattr(args, "preset", None):
        from nav.presets import load_preset

        preset = load_preset(args.preset)
    builders = {"method1": method1_config, "method2": method2_config}
    return {n: {**preset.get(n, {}), **builders[n](args)} for n in names if n in builders}


__all__ = ["METHOD_CHOICES", "add_replay_options", "check_method_options", "method1_config", "method2_config",
           "method_configs"]
