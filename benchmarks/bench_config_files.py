"""Cost of the studio's configuration files: generating, writing and loading the 62-camera
calibration, and loading the 62-camera rig file. Prints a small table (median of repeats).

    .venv/bin/python benchmarks/bench_config_files.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import tempfile
import time
from collections.abc import Callable

from acquisition.rigfile import load_rig_file
from inference.geometry import studio_rig
from inference.geometry.calibration_file import load_calibration, save_calibration

REPO = pathlib.Path(__file__).resolve().parents[1]
EXAMPLE_RIG = REPO / "deploy" / "rigs" / "paper-62cam-6host.toml"


def _median_ms(work: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        work()
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args()
    rig = studio_rig(62)
    with tempfile.TemporaryDirectory() as tmp:
        calibration = pathlib.Path(tmp) / "calibration.toml"
        save_calibration(rig.cameras, calibration)
        rows = [
            ("studio_rig(62)", _median_ms(lambda: studio_rig(62), args.repeats)),
            (
                "save_calibration, 62 cameras",
                _median_ms(lambda: save_calibration(rig.cameras, calibration), args.repeats),
            ),
            (
                "load_calibration, 62 cameras",
                _median_ms(lambda: load_calibration(calibration), args.repeats),
            ),
            (
                "load_rig_file, 62 cameras / 6 hosts",
                _median_ms(lambda: load_rig_file(EXAMPLE_RIG), args.repeats),
            ),
        ]
    width = max(len(name) for name, _ in rows)
    print(f"{'operation':<{width}}  median ms ({args.repeats} repeats)")
    for name, ms in rows:
        print(f"{name:<{width}}  {ms:9.2f}")


if __name__ == "__main__":
    main()
