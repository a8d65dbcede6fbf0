"""``seatrial check trial.mcap [--json] [--apply -o fixed.mcap]``: frames, units, clocks and mounting, before trusting a dataset."""

from __future__ import annotations

NAME = "check"
ORDER = 33
HELP = "check a dataset's frames, units, timing and mounting against its IMU and reference"
DESCRIPTION = (
    "Check a dataset before trusting it: gravity's axis and magnitude, each gyro and accelerometer axis's sign, "
    "scale and unit against the reference attitude (truth, heading or GNSS course), each stream's clock against "
    "the IMU's by cross-correlation, rates, jitter and gaps, the DVL's yaw misalignment and scale against GNSS "
    "on the GNSS leg, the GNSS (or reference) lever arm from the velocities against the DVL in turns, lever-arm "
    "plausibility and the IMU's grade. A clean trial gives no finding. --apply writes "
    "a copy of the dataset (every record kept, raw data untouched) with the corrections as calibration metadata, "
    "which `seatrial replay` honours."
)


def add_arguments(parser) -> None:
    parser.add_argument("path", nargs="+", help="the trial (MCAP); or a rotated set as one trial: its files, a glob or its folder")
    parser.add_argument("--json", action="store_true", help='print {"findings": [...], "summary": {...}} as JSON')
    parser.add_argument("--apply", action="store_true", help="write the corrections as calibration metadata (needs -o)")
    parser.add_argument("-o", "--output", metavar="FILE", default=None, help="with --apply: the dataset to write")
    parser.add_argument("--force", action="store_true", help="replace the output file if it exists")


def run(args) -> int:
    import json
    import pathlib
    import sys

    from nav.check import check
    from nav.dataset import load
    from schemas.dataset import DatasetError

    from schemas.dataset_set import refuse_set, single

    args.path = single(args.path)
    if args.apply:
        refuse_set(args.path, "check --apply")
    if args.apply and not args.output:
        raise ValueError("--apply needs -o FILE (the corrected dataset; the input is never changed)")
    if args.output and not args.apply:
        raise ValueError("-o is for --apply")
    if args.apply:
        out = pathlib.Path(args.output)
        if out.exists() and not args.force:
            raise DatasetError(str(out), "exists (use --force to replace it)")
        if out.resolve() == pathlib.Path(args.path).resolve():
            raise DatasetError(str(out), "is the input: write the corrected dataset to another file")
    trial = load(args.path)
    report = check(trial)
    if args.json:
        print(json.dumps(report.as_dict(), indent=1))
    else:
        _print(report)
    if args.apply:
        from nav.calibration import merge
        from schemas.dataset import DATASET_METADATA, SCHEMA_VERSION, DatasetReader, _meta_value
        from schemas.rewrite import rewrite

        cal = merge(dict(trial.info.get("calibration") or {}), report.calibration())
        info = DatasetReader(args.path).metadata().get(DATASET_METADATA) or {"schema_version": str(SCHEMA_VERSION)}
        rewrite(args.path, out, metadata={DATASET_METADATA: {**info, "calibration": _meta_value(cal)}})
        n = sum(1 for f in report.findings if f.correction)
        print(f"wrote {out}: {n} correction{'' if n == 1 else 's'} as calibration metadata", file=sys.stderr)
    return 0


def _print(report) -> None:
    if not report.findings:
        print("no finding: frames, units, clocks and mounting agree with the reference")
    else:
        print(f"{len(report.findings)} finding{'' if len(report.findings) == 1 else 's'}:")
        for f in report.findings:
            value = f"{f.value:+g}" if isinstance(f.value, (int, float)) else str(f.value)
            print(f"  {f.stream:<14} {f.kind:<17} {value} {f.unit}  (confidence {f.confidence:.2f}){'' if f.correction else '  [not corrected by --apply]'}")
            print(f"      {f.evidence}")
    s = report.summary
    if "imu_grade" in s:
        print(f"IMU grade: {s['imu_grade']['grade']} (angle random walk {s['imu_grade']['angle_random_walk_deg_rth']} deg/sqrt(h))")
    if "reference" in s:
        print(f"reference: {s['reference']}")
    if "lever_arm" in s:
        la = s["lever_arm"]
        verdict = (f"proposed {la['proposed_m']} m (--apply uses it)" if la["significant"] else
                   f"not significant at p {la['p_value']:.3g}: the stated {la['stated_m']} m kept")
        print(f"GNSS lever arm from the data ({la['source']} against the DVL, {la['pings']} pings): "
              f"{la['found_m']} m beyond the stated, sd {la['sd_m']} m; {verdict}")
    for name, r in (s.get("streams") or {}).items():
        print(f"  {name:<14} {r['rate_hz']:>9.3f} Hz  jitter {r['jitter_s'] * 1e3:.3f} ms  gaps {r['gaps']}")
