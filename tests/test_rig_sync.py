"""The rig file's optional [sync] table: defaults, typed values and rejected input."""

from __future__ import annotations

import pathlib

import pytest

from acquisition.config_schema import ConfigError
from acquisition.rigfile import SyncSettings, load_rig_file

RIG = """\
[[host]]
name = "solo"
address = "127.0.0.1"

[[camera]]
name = "cam_1"
serial = "SIM-1"
host = "solo"
backend = "sim"

[trigger]
device = "sim"
host = "solo"

[storage]
volume = "/tmp/oms-ring"

[endpoints]
control = "tcp://127.0.0.1:5550"
telemetry = "tcp://127.0.0.1:5551"
pose_stream = "tcp://127.0.0.1:5552"
"""


def write(tmp_path: pathlib.Path, extra: str) -> pathlib.Path:
    path = tmp_path / "rig.toml"
    path.write_text(RIG + extra)
    return path


def test_absent_sync_table_gives_the_defaults(tmp_path):
    sync = load_rig_file(write(tmp_path, "")).sync
    assert sync == SyncSettings()
    assert (sync.skew_alarm_ms, sync.stall_timeout_s, sync.reorder_window_pulses) == (1.0, 2.0, 8)
    assert sync.receive_latency_ms is None


def test_sync_values_are_read(tmp_path):
    rig = load_rig_file(write(tmp_path, "[sync]\nskew_alarm_ms = 5\nreceive_latency_ms = 12.5\n"))
    assert rig.sync.skew_alarm_ms == 5.0 and rig.sync.receive_latency_ms == 12.5


@pytest.mark.parametrize(
    ("table", "message"),
    [
        (
            "skew_alarm = 1.0",
            r"\[sync\]: unknown key 'skew_alarm' \(did you mean 'skew_alarm_ms'\?\)$",
        ),
        (
            "skew_alarm_ms = 0",
            r"\[sync\]: sync setting skew_alarm_ms must be a number > 0, got 0.0$",
        ),
        (
            "reorder_window_pulses = 2.5",
            r"\[sync\]: key 'reorder_window_pulses' must be an integer, got the number 2.5$",
        ),
        (
            "reorder_window_pulses = 0",
            r"\[sync\]: sync setting reorder_window_pulses must be an integer >= 1, got 0$",
        ),
        (
            'stall_timeout_s = "2"',
            r"\[sync\]: key 'stall_timeout_s' must be a number, got the string '2'$",
        ),
        (
            "receive_latency_ms = -1",
            r"\[sync\]: sync setting receive_latency_ms must be a number >= 0, got -1.0$",
        ),
    ],
)
def test_bad_sync_values_are_named(tmp_path, table, message):
    path = write(tmp_path, f"[sync]\n{table}\n")
    with pytest.raises(ConfigError, match=f"^{path}: {message}"):
        load_rig_file(path)


def test_sync_must_be_a_table(tmp_path):
    path = tmp_path / "rig.toml"
    path.write_text("sync = 3\n" + RIG)
    with pytest.raises(
        ConfigError, match=rf"^{path}: \[sync\]: must be a table, got the number 3$"
    ):
        load_rig_file(path)
