"""deploy/: the systemd units verify, the install script is shellcheck-clean and refuses bad input."""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess

import pytest

from global_server.protocol.curve import init_keys

DEPLOY = pathlib.Path(__file__).resolve().parent.parent / "deploy"
UNITS = ("oms-local-server@.service", "oms-global-server.service")


def test_the_systemd_units_verify(tmp_path):
    prefix = tmp_path / "prefix"
    (prefix / "venv" / "bin").mkdir(parents=True)
    oms = prefix / "venv" / "bin" / "oms"
    oms.write_text("#!/bin/sh\nexit 0\n")
    oms.chmod(0o755)
    for unit in UNITS:  # as install.sh writes them: the prefix substituted
        text = (DEPLOY / "systemd" / unit).read_text().replace("/opt/oms", str(prefix))
        (tmp_path / unit).write_text(text)
    shutil.copy(tmp_path / UNITS[0], tmp_path / "oms-local-server@local1.service")
    done = subprocess.run(
        ["systemd-analyze", "verify", "oms-local-server@local1.service", UNITS[1]],
        cwd=tmp_path, capture_output=True, text=True, check=False,
    )
    assert done.returncode == 0, done.stderr
    assert "Unknown" not in done.stderr and "ignoring" not in done.stderr, done.stderr


def test_the_install_script_is_shellcheck_clean():
    done = subprocess.run(["shellcheck", str(DEPLOY / "install.sh"), str(DEPLOY / "nic-settings.sh")],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stdout


@pytest.fixture
def keys(tmp_path):
    init_keys(tmp_path / "keys")
    return tmp_path / "keys"


def install(*args):
    return subprocess.run([str(DEPLOY / "install.sh"), *args], capture_output=True, text=True, check=False,
                          env={**os.environ, "PATH": os.environ["PATH"]})


def test_the_install_dry_run_names_every_step(keys):
    rig = DEPLOY / "rigs" / "paper-62cam-6host.toml"
    done = install("local", "local1", "--rig", str(rig), "--keys", str(keys), "--prefix", "/srv/x", "--dry-run")
    assert done.returncode == 0, done.stderr
    out = done.stdout
    assert "+ sysctl -p /etc/sysctl.d/60-oms-camera-network.conf" in out
    assert "+ systemctl enable --now oms-local-server@local1.service" in out
    assert "/srv/x/venv/bin/pip install --upgrade" in out


@pytest.mark.parametrize(("args", "message"), [
    (["local", "nope"], "declares no [[host]] named 'nope'"),
    (["middle"], "role must be 'local' or 'global', got 'middle'"),
    (["global", "--prefix", "rel"], "--prefix must be an absolute path, got 'rel'"),
])
def test_the_install_script_refuses_bad_input(keys, args, message):
    rig = DEPLOY / "rigs" / "paper-62cam-6host.toml"
    role, rest = args[0], args[1:]
    head = [role, *rest[:1]] if role == "local" else [role]
    tail = rest[1:] if role == "local" else rest
    done = install(*head, "--rig", str(rig), "--keys", str(keys), *tail, "--dry-run")
    assert done.returncode == 2
    line = done.stderr.strip()
    assert line.startswith("install: ") and line.endswith(message) and "\n" not in line, line
