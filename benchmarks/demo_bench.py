"""The figures of ``oms demo`` (issue: the whole appliance in one command), fixed scene seed 0.

Runs the demo (every part in its own process, global_server/demo.py) once per setting and
prints one row each: frames received / expected, gaps, pose coverage, median and p90 3D
error, pulse-to-pose latency p50 / p99, real-time factor, startup and wall time. The
settings: the defaults (8 cameras, 5 Hz, 10 s, 640 x 512), the same without the causal
refiner, and 4 cameras (the lightest studio the issue names).

    PYTHONPATH=$PWD .venv/bin/python benchmarks/demo_bench.py [--duration 10] [--only default]
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import tempfile
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from global_server.demo import DemoConfig, run_demo

SETTINGS = {
    "default": {},
    "no-refine": {"refine": False},
    "4-cameras": {"cameras": 4},
}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--only", choices=sorted(SETTINGS), action="append")
    args = parser.parse_args()
    rows = []
    for name in args.only or list(SETTINGS):
        with tempfile.TemporaryDirectory(prefix="oms-demo-bench-") as tmp:
            started = time.monotonic()
            report = run_demo(DemoConfig(pathlib.Path(tmp), duration_s=args.duration, **SETTINGS[name]))
            wall = time.monotonic() - started
        lat = report["latency_ms"]
        rows.append({"setting": name, "frames": f"{report['frames_received']}/{report['frames_expected']}",
                     "gaps": report["gaps"], "pose_coverage": report["pose_coverage"],
                     "median_error_mm": None if report["median_error_m"] is None else report["median_error_m"] * 1000,
                     "p90_error_mm": None if report["p90_error_m"] is None else report["p90_error_m"] * 1000,
                     "latency_p50_ms": lat["p50"], "latency_p99_ms": lat["p99"],
                     "real_time_factor": report["real_time_factor"], "startup_s": report["startup_s"],
                     "wall_s": round(wall, 1), "per_landmark_mm": {k: None if v is None else round(v * 1000, 1)
                                                                    for k, v in report["per_landmark_median_error_m"].items()}})  # fmt: skip
        print(json.dumps(rows[-1]), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
