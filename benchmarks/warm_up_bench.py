"""First-call and warm triangulation times: cold compile, loading numba's cache, warm calls.

    .venv/bin/python benchmarks/warm_up_bench.py

Each "first call" runs in a fresh interpreter with its own NUMBA_CACHE_DIR: the first
with an empty cache (a fresh install: numba compiles), the second with the cache the first
left (every later process on the machine). Reported: the interpreter's import time, the
``warm_up()`` call, and a warm single-frame ``triangulate`` on 62 views afterwards.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import tempfile

REPO = pathlib.Path(__file__).resolve().parents[1]

SCRIPT = """
import time
started = time.perf_counter()
from inference.geometry import studio_rig, triangulate, warm_up
from inference.geometry.triangulation_synthetic import synthetic_detections
imported = time.perf_counter() - started
warm = warm_up()
rig = studio_rig(62)
frame = synthetic_detections(rig, 1, seed=1).points2d[0]
triangulate(frame, rig)
times = []
for _ in range(200):
    t = time.perf_counter()
    triangulate(frame, rig)
    times.append(time.perf_counter() - t)
times.sort()
print(f"{imported:.2f} {warm:.2f} {times[len(times) // 2] * 1000:.3f}")
"""


def main() -> None:
    with tempfile.TemporaryDirectory() as cache:
        env = {
            **os.environ,
            "PYTHONPATH": str(REPO),
            "NUMBA_CACHE_DIR": cache,
            "NUMBA_NUM_THREADS": "1",
        }
        print(
            f"{'process':28s} {'import s':>9s} {'warm_up s':>9s} {'warm call ms (62 views)':>24s}"
        )
        for label in ("first ever (empty cache)", "later (cache filled)"):
            done = subprocess.run(
                [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, check=True
            )
            imported, warm, call = done.stdout.split()
            print(f"{label:28s} {imported:>9s} {warm:>9s} {call:>24s}")
    one, _, _ = os.getloadavg()
    print(f"load average {one:.2f} (1 min) on {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()
