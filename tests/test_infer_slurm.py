"""The SLURM array job of ``oms infer``: shellcheck-clean, and its steps run shards and the merge."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from global_server import cli
from inference.offline import load_npz
from tests.infer_helpers import record_session, tiny_model

SCRIPT = pathlib.Path(__file__).parents[1] / "deploy" / "slurm" / "oms-infer-array.sbatch"
ROOT = SCRIPT.parents[2]


def test_the_array_job_script_is_shellcheck_clean() -> None:
    shellcheck = shutil.which("shellcheck")
    assert shellcheck is not None, "shellcheck is missing: deploy/packages/test-apt.txt installs it"
    result = subprocess.run(
        [shellcheck, "--shell=bash", str(SCRIPT)], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stdout + result.stderr


def _fake_tools(bin_dir: pathlib.Path, calls: pathlib.Path) -> None:
    bin_dir.mkdir()
    (bin_dir / "sbatch").write_text(
        f'#!/usr/bin/env bash\necho "$*" >> {calls}\necho $((4000 + $(wc -l < {calls})))\n'
    )
    (bin_dir / "oms").write_text(
        f'#!/usr/bin/env bash\nexec {sys.executable} -m global_server.cli "$@"\n'
    )
    for tool in ("sbatch", "oms"):
        (bin_dir / tool).chmod(0o755)


@pytest.mark.system
def test_the_array_job_submits_shards_then_a_dependent_merge_whose_output_equals_one_run(
    tmp_path,
) -> None:
    session = record_session(tmp_path)
    model = tiny_model(tmp_path / "tiny.onnx")
    calls = tmp_path / "sbatch-calls.txt"
    _fake_tools(tmp_path / "bin", calls)
    out = tmp_path / "out"
    env = {**os.environ, "PATH": f"{tmp_path / 'bin'}:{os.environ['PATH']}", "PYTHONPATH": str(ROOT),
           "SESSION": str(session.folder), "MODEL": str(model), "OUT": str(out), "SHARDS": "2",
           "CALIBRATION": str(session.calibration), "OMS_INFER_ARGS": "--chunk-size 4"}  # fmt: skip

    def step(*args: str, **extra: str) -> subprocess.CompletedProcess:
        return subprocess.run(["bash", str(SCRIPT), *args], env={**env, **extra}, capture_output=True,
                              text=True, check=False, timeout=100)  # fmt: skip

    submitted = step()
    assert submitted.returncode == 0, submitted.stderr
    array_call, merge_call = calls.read_text().splitlines()
    assert "--array=1-2" in array_call and array_call.endswith(" shard")
    assert "--dependency=afterok:4001" in merge_call and merge_call.endswith(" merge")
    for task in ("1", "2"):
        done = step("shard", SLURM_ARRAY_TASK_ID=task)
        assert done.returncode == 0, done.stderr
    again = step("shard", SLURM_ARRAY_TASK_ID="2")  # a requeued task that had finished
    assert again.returncode == 0 and "already done" in again.stdout
    merged = step("merge")
    assert merged.returncode == 0, merged.stderr
    whole = tmp_path / "whole.npz"
    args = ["infer", str(session.folder), "--model", str(model), "--calibration", str(session.calibration),
            "-o", str(whole), "--chunk-size", "4"]  # fmt: skip
    assert cli.main(args) == 0
    a, b = load_npz(out / "POSES.npz"), load_npz(whole)
    np.testing.assert_array_equal(a.points3d, b.points3d)
    np.testing.assert_array_equal(a.n_views, b.n_views)
    assert (out / "POSES.csv").exists()


def test_the_array_job_names_a_missing_setting(tmp_path) -> None:
    env = {k: v for k, v in os.environ.items() if k not in ("SESSION", "MODEL", "OUT")}
    result = subprocess.run(
        ["bash", str(SCRIPT)], env=env, capture_output=True, text=True, check=False, timeout=30
    )
    assert result.returncode == 2
    assert (
        result.stderr.strip()
        == "oms-infer-array: set SESSION (see the comment at the top of this script)"
    )
