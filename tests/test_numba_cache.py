"""The compiled kernels never stop triangulation for want of a writable cache folder.

Each case runs in a fresh interpreter, with numba restricted to the user-provided cache
locator (``NUMBA_CACHE_LOCATOR_CLASSES``) pointed at a folder that cannot be created even
by root (``/dev/null/...``): the situation of a user who can write neither the installed
package nor a home folder. Before the fallback, importing the kernels raised
``RuntimeError: cannot cache function 'undistort_point': no locator available``.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]

SCRIPT = """
import sys, tempfile
tempfile.tempdir = sys.argv[1]
import numba
import numpy as np
from inference.geometry import studio_rig, triangulate
from inference.geometry.numba_cache import CACHE
from inference.geometry.triangulation_synthetic import synthetic_detections
valid = -1
if sys.argv[2] == "triangulate":
    rig = studio_rig(4)
    data = synthetic_detections(rig, 2, seed=1, noise_px=0.0)
    valid = int(triangulate(data.points2d, rig, backend="numba").valid.sum())
print(CACHE, numba.config.CACHE_DIR, valid)
"""


def _run(tmp_dir: str, what: str = "triangulate") -> subprocess.CompletedProcess[str]:
    env = {
        **os.environ,
        "PYTHONPATH": str(REPO),
        "NUMBA_CACHE_LOCATOR_CLASSES": "UserProvidedCacheLocator",
        "NUMBA_CACHE_DIR": "/dev/null/no-cache-here",
        "HOME": "/dev/null/no-home",
    }
    return subprocess.run(
        [sys.executable, "-c", SCRIPT, tmp_dir, what],
        env=env,
        capture_output=True,
        text=True,
        timeout=100,
    )


def test_falls_back_to_a_private_folder_under_the_temporary_directory(
    tmp_path: pathlib.Path,
) -> None:
    done = _run(str(tmp_path))
    assert done.returncode == 0, done.stderr
    cached, folder, valid = done.stdout.split()
    assert cached == "True"
    assert folder == str(tmp_path / f"oms-numba-cache-{os.geteuid()}")
    assert (tmp_path / f"oms-numba-cache-{os.geteuid()}").stat().st_mode & 0o777 == 0o700
    assert int(valid) == 2 * 13  # two noiseless frames: every landmark triangulated


def test_runs_uncached_when_nothing_is_writable(tmp_path: pathlib.Path) -> None:
    done = _run("/dev/null/no-tmp")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[0] == "False"
    assert int(done.stdout.split()[2]) == 2 * 13
    assert "the triangulation kernels compile in every process" in done.stderr


def test_a_fallback_folder_another_user_could_write_is_not_used(tmp_path: pathlib.Path) -> None:
    shared = tmp_path / f"oms-numba-cache-{os.geteuid()}"
    shared.mkdir(mode=0o777)
    shared.chmod(0o777)  # as if planted by someone else: cached kernels are unpickled on load
    done = _run(str(tmp_path), "import")
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[0] == "False"
