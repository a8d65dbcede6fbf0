"""Method 2 over many seeds of the default trial: the issue 5 bars, with a figure.

    python bench/method2_seeds.py [--seeds 1-20] [--heading-aid none|gyrocompass|both] [-o docs/method2]

For each seed: simulate the 70-minute trial (--scenario, default tokyo-bay-clean) in memory, replay it
through nav.replay (GNSS blinded at the outage start, truth removed), and
evaluate over the 60-minute outage. Prints one line per seed and the summary
over seeds; writes ``seeds.png`` (p95 and max horizontal error per seed, with
the 100 m IMO A.953 line and the paper's 579 m) and ``seeds.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time


def _seeds(text: str) -> list[int]:
    out: list[int] = []
    for part in text.split(","):
        if "-" in part:
            a, b = part.split("-")
            out.extend(range(int(a), int(b) + 1))
        else:
            out.append(int(part))
    return out


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", default="1-20")
    p.add_argument("--scenario", default="tokyo-bay-clean",
                   help="the simulated trial (default tokyo-bay-clean, the trial docs/method2.md's table is on; "
                        "tokyo-bay is the paper's conditions)")
    p.add_argument("--heading-aid", default="both", choices=["none", "gyrocompass", "both"])
    p.add_argument("-o", "--output", default=None, help="folder for seeds.png and seeds.json")
    args = p.parse_args()

    import numpy as np

    import sim
    from nav.replay import replay

    aids = ["none", "gyrocompass"] if args.heading_aid == "both" else [args.heading_aid]
    rows: dict[str, list[dict]] = {a: [] for a in aids}
    keys = ("max_horizontal_error_m", "p95_horizontal_error_m", "final_horizontal_error_m", "max_heading_error_deg",
            "max_roll_error_deg", "max_pitch_error_deg", "dvl_rejected", "dvl_held", "nees_mean", "nees_nav_mean",
            "nees_nav_mean_outage", "runtime_s")
    for seed in _seeds(args.seeds):
        t = time.perf_counter()
        trial = sim.simulate(args.scenario, seed).as_trial()
        for aid in aids:
            _, _, summary = replay(trial, "2", config={"method2": {"heading_aid": aid}})
            m = summary["methods"]["method2"]
            row = {"seed": seed, **{k: m.get(k) for k in keys}}
            rows[aid].append(row)
            print(f"seed {seed:2d} aid {aid:11s} max {row['max_horizontal_error_m']:7.1f} m  p95 "
                  f"{row['p95_horizontal_error_m']:7.1f} m  final {row['final_horizontal_error_m']:7.1f} m  heading "
                  f"{row['max_heading_error_deg']:5.2f} deg  roll {row['max_roll_error_deg']:.2f} pitch "
                  f"{row['max_pitch_error_deg']:.2f} deg  rejected {row['dvl_rejected']:3d}  NEES {row['nees_mean']:.1f} "
                  f"(nav {row['nees_nav_mean']:.1f}, outage {row['nees_nav_mean_outage']:.1f})  held {row['dvl_held']}  "
                  f"{row['runtime_s']:.2f} s", flush=True)
        _ = t
    summary = {}
    for aid, rs in rows.items():
        mx = np.array([r["max_horizontal_error_m"] for r in rs])
        p95 = np.array([r["p95_horizontal_error_m"] for r in rs])
        summary[aid] = {
            "seeds": len(rs),
            "max_horizontal_error_m_worst": float(mx.max()),
            "max_horizontal_error_m_mean": float(mx.mean()),
            "p95_horizontal_error_m_worst": float(p95.max()),
            "p95_horizontal_error_m_mean": float(p95.mean()),
            "max_roll_error_deg_worst": float(max(r["max_roll_error_deg"] for r in rs)),
            "max_pitch_error_deg_worst": float(max(r["max_pitch_error_deg"] for r in rs)),
            "nees_nav_mean": float(np.mean([r["nees_nav_mean"] for r in rs])),
            "nees_nav_mean_outage": float(np.mean([r["nees_nav_mean_outage"] for r in rs])),
            "nees_nav_mean_outage_worst": float(max(r["nees_nav_mean_outage"] for r in rs)),
            "nees_nav_outage_within_27": int(sum(r["nees_nav_mean_outage"] <= 27.0 for r in rs)),
        }
        s = summary[aid]
        print(f"{aid}: {s['seeds']} seeds, max horizontal error worst {s['max_horizontal_error_m_worst']:.1f} m "
              f"(mean {s['max_horizontal_error_m_mean']:.1f}), p95 worst {s['p95_horizontal_error_m_worst']:.1f} m "
              f"(mean {s['p95_horizontal_error_m_mean']:.1f}), roll/pitch worst {s['max_roll_error_deg_worst']:.2f}/"
              f"{s['max_pitch_error_deg_worst']:.2f} deg; NEES nav mean {s['nees_nav_mean']:.1f}, over the outage "
              f"{s['nees_nav_mean_outage']:.1f} (worst {s['nees_nav_mean_outage_worst']:.1f}, within 27 on "
              f"{s['nees_nav_outage_within_27']} of {s['seeds']})")
    if args.output:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        os.makedirs(args.output, exist_ok=True)
        fig, axes = plt.subplots(1, len(aids), figsize=(6.5 * len(aids), 4.5), squeeze=False)
        for ax, aid in zip(axes[0], aids):
            rs = rows[aid]
            seeds = [r["seed"] for r in rs]
            ax.bar(np.array(seeds) - 0.2, [r["max_horizontal_error_m"] for r in rs], 0.4, label="max")
            ax.bar(np.array(seeds) + 0.2, [r["p95_horizontal_error_m"] for r in rs], 0.4, label="95th percentile")
            ax.axhline(100.0, color="k", ls="--", lw=1, label="IMO A.953: 100 m (95 %)")
            if aid == "none":
                ax.axhline(579.0, color="tab:red", ls=":", lw=1, label="paper, Method 2: 579 m")
            ax.set_xlabel("seed")
            ax.set_ylabel("horizontal error over the 60-min outage (m)")
            ax.set_title(f"Method 2, heading aid: {aid}")
            ax.set_xticks(seeds)
            ax.legend(fontsize=8)
            ax.grid(axis="y", alpha=0.3)
        fig.tight_layout()
        fig.savefig(os.path.join(args.output, "seeds.png"), dpi=110)
        with open(os.path.join(args.output, "seeds.json"), "w", encoding="utf-8") as fh:
            json.dump({"rows": rows, "summary": summary}, fh, indent=2)
        print(f"wrote {os.path.join(args.output, 'seeds.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
