"""Unit tests of the GenICam layer's pure parts: frame-id gaps, the configuration planner
(against an in-memory feature map), pre-flight judgement, the lifecycle, grab statistics."""

from __future__ import annotations

import dataclasses
import pathlib
from xml.etree import ElementTree

import numpy as np
import pytest

from acquisition.cameras import preflight
from acquisition.cameras.frame_ids import FrameIdUnwrapper, count_lost, frames_lost_between
from acquisition.cameras.genicam_features import (
    FeatureKind,
    FeatureValue,
    FeatureWrite,
    apply_plan,
    plan_configuration,
)
from acquisition.cameras.grab_stats import FrameRecord, summarize
from acquisition.cameras.lifecycle import CameraState, CameraStateError, Lifecycle
from acquisition.cameras.pixels import pixel_view
from acquisition.cameras.preflight import PreflightInputs, judge_preflight, socket_buffer_problem
from acquisition.cameras.protocol import (
    CameraSettings,
    ConfigurationRefused,
    FrameStatus,
    PixelFormat,
    TriggerMode,
)

# -- frame ids -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("previous", "current", "lost"),
    [
        (65400, 65401, 0),
        (65535, 1, 0),
        (65534, 2, 2),
        (65535, 3, 2),
        (10, 14, 3),
        (70000, 70001, 0),  # 64-bit extended ids count on
    ],
)
def test_frames_lost_between(previous: int, current: int, lost: int) -> None:
    assert frames_lost_between(previous, current) == lost


def test_a_repeated_frame_id_is_an_error() -> None:
    with pytest.raises(
        ValueError, match=r"^frame id went from 7 to 7: not increasing and not a 16-bit wrap$"
    ):
        frames_lost_between(7, 7)


# -- the planner -----------------------------------------------------------------------


class DictFeatures:
    """A FeatureAccess over a dict: name -> (kind, value, range or entries)."""

    def __init__(self, features: dict[str, tuple[FeatureKind, FeatureValue, object]]) -> None:
        self.features = dict(features)
        self.written: list[tuple[str, FeatureValue]] = []

    def kind(self, name: str) -> FeatureKind | None:
        return self.features[name][0] if name in self.features else None

    def int_range(self, name: str) -> tuple[int, int, int]:
        return self.features[name][2]  # type: ignore[return-value]

    def float_range(self, name: str) -> tuple[float, float]:
        return self.features[name][2]  # type: ignore[return-value]

    def enum_entries(self, name: str) -> tuple[str, ...]:
        return self.features[name][2]  # type: ignore[return-value]

    def read(self, name: str) -> FeatureValue:
        return self.features[name][1]

    def write(self, name: str, value: FeatureValue) -> None:
        if name == "Gain" and value == 6.0:
            raise OSError("device busy")
        self.written.append((name, value))


def blackfly_like() -> DictFeatures:
    E, N, F, B = (
        FeatureKind.ENUMERATION,
        FeatureKind.INTEGER,
        FeatureKind.FLOAT,
        FeatureKind.BOOLEAN,
    )
    return DictFeatures(
        {
            "ExposureAuto": (E, "Continuous", ("Off", "Once", "Continuous")),
            "GainAuto": (E, "Continuous", ("Off", "Continuous")),
            "BalanceWhiteAuto": (E, "Continuous", ("Off", "Continuous")),
            "PixelFormat": (E, "Mono8", ("Mono8", "Mono12p", "BayerRG8")),
            "WidthMax": (N, 1440, None),
            "HeightMax": (N, 1080, None),
            "Width": (N, 1440, (8, 1440, 8)),
            "Height": (N, 1080, (8, 1080, 2)),
            "OffsetX": (N, 16, (0, 1432, 4)),
            "OffsetY": (N, 0, (0, 1072, 2)),
            "ExposureTime": (F, 5000.0, (10.0, 30e6)),
            "Gain": (F, 0.0, (0.0, 47.99)),
            "AcquisitionFrameRateEnable": (B, True, None),
            "AcquisitionFrameRate": (F, 30.0, (1.0, 226.0)),
            "TriggerSelector": (E, "FrameStart", ("FrameStart", "AcquisitionStart")),
            "TriggerMode": (E, "Off", ("Off", "On")),
            "TriggerSource": (E, "Software", ("Software", "Line0", "Line2", "Line3")),
            "TriggerActivation": (E, "RisingEdge", ("RisingEdge", "FallingEdge")),
            "GevSCPSPacketSize": (N, 1500, (576, 9000, 4)),
            "GevSCPD": (N, 0, (0, 65535, 1)),
        }
    )


def test_the_plan_switches_auto_off_and_orders_region_and_trigger_writes() -> None:
    features = blackfly_like()
    settings = CameraSettings(width=1280, height=1024, offset_x=80, offset_y=28, packet_size=9000)
    plan = plan_configuration("19061234", settings, features, is_gige=True)
    assert plan.writes == [
        FeatureWrite("ExposureAuto", "Off"),
        FeatureWrite("GainAuto", "Off"),
        FeatureWrite("BalanceWhiteAuto", "Off"),
        FeatureWrite("PixelFormat", "Mono8"),
        FeatureWrite("OffsetX", 0),  # first, so that the new width fits whatever the offset was
        FeatureWrite("Width", 1280),
        FeatureWrite("OffsetX", 80),
        FeatureWrite("Height", 1024),
        FeatureWrite("OffsetY", 28),
        FeatureWrite("ExposureTime", 5000.0),
        FeatureWrite("Gain", 0.0),
        FeatureWrite("AcquisitionFrameRateEnable", False),
        FeatureWrite("TriggerSelector", "FrameStart"),
        FeatureWrite("TriggerSource", "Line0"),
        FeatureWrite("TriggerActivation", "RisingEdge"),
        FeatureWrite("TriggerMode", "On"),
        FeatureWrite("GevSCPSPacketSize", 9000),
    ]
    assert plan.notes == []


def test_free_run_writes_the_rate_before_the_trigger_mode() -> None:
    settings = CameraSettings(
        width=1440, height=1080, trigger_mode=TriggerMode.OFF, frame_rate_hz=60.0
    )
    writes = plan_configuration("19061234", settings, blackfly_like(), is_gige=True).writes
    names = [w.feature for w in writes]
    assert names.index("AcquisitionFrameRate") < names.index("TriggerMode")
    assert FeatureWrite("AcquisitionFrameRateEnable", True) in writes
    assert FeatureWrite("TriggerMode", "Off") in writes


def test_every_problem_is_listed_and_nothing_is_written() -> None:
    features = blackfly_like()
    bad = CameraSettings(
        width=1281,
        height=1024,
        offset_x=200,
        pixel_format=PixelFormat.RGB8,
        exposure_us=5.0,
        gain_db=60.0,
        inter_packet_delay=70000,
    )
    with pytest.raises(
        ConfigurationRefused,
        match=(
            r"^camera 19061234 refused the configuration \(nothing written\): "
            r"PixelFormat 'RGB8' is not offered \(offered: Mono8, Mono12p, BayerRG8\); "
            r"Width 1281 is not 8 plus a multiple of 8; "
            r"ExposureTime 5 µs is out of range 10\.\.3e\+07 µs; Gain 60 dB is out of range 0\.\.47\.99 dB; "
            r"GevSCPD 70000 is out of range 0\.\.65535$"
        ),
    ):
        plan_configuration("19061234", bad, features, is_gige=True)
    assert features.written == []


def test_offset_beyond_the_sensor_is_refused() -> None:
    settings = CameraSettings(width=1280, height=1024, offset_x=200)
    with pytest.raises(
        ConfigurationRefused, match=r"OffsetX 200 \+ Width 1280 exceeds the sensor's 1440$"
    ):
        plan_configuration("19061234", settings, blackfly_like(), is_gige=True)


def test_a_write_the_device_refuses_names_feature_value_and_progress() -> None:
    features = blackfly_like()
    plan = plan_configuration(
        "19061234", CameraSettings(width=1440, height=1080, gain_db=6.0), features, True
    )
    with pytest.raises(
        ConfigurationRefused,
        match=(r"^camera 19061234 refused Gain = 6\.0 after 8 of 14 writes: device busy$"),
    ):
        apply_plan("19061234", plan, features, (OSError,))


def test_a_device_without_exposure_or_gain_gets_notes_not_a_refusal() -> None:
    features = blackfly_like()
    del features.features["ExposureTime"], features.features["Gain"]
    plan = plan_configuration(
        "cam", CameraSettings(width=1440, height=1080), features, is_gige=False
    )
    assert plan.notes == [
        "exposure: the camera offers no ExposureTime or ExposureTimeAbs; exposure_us not applied",
        "gain: the camera offers no Gain feature in dB; gain_db not applied",
    ]


# -- pre-flight --------------------------------------------------------------------------


def inputs(**changes: object) -> PreflightInputs:
    base = PreflightInputs(
        camera_id="19061234",
        trigger_rate_hz=30.0,
        payload_bytes=1280 * 1024,
        exposure_us=5000.0,
        readout_us=9000.0,
        max_frame_rate_hz=80.0,
        link_speed_bps=1e9,
        temperature_c=45.0,
        packet_resends=0,
    )
    return dataclasses.replace(base, **changes)


def test_a_sound_camera_passes_preflight() -> None:
    report = judge_preflight(inputs())
    assert report.ok and report.notes == () and report.link_speed_mbps == 1000.0


def test_preflight_problems_name_what_does_not_fit() -> None:
    report = judge_preflight(inputs(trigger_rate_hz=90.0, temperature_c=75.5))
    assert report.problems == (
        "exposure plus readout (14000 µs) does not fit the trigger period (11111 µs at 90 Hz)",
        "the stream (944 Mbit/s) exceeds 90% of the 1000 Mbit/s link",
        "device temperature 75.5 °C exceeds 70 °C",
    )


def test_the_socket_buffer_problem_names_the_fixing_sysctl(
    tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    assert socket_buffer_problem(1310720, None) is None
    assert socket_buffer_problem(1310720, 67108864) is None
    expected = (
        "socket receive buffer limit net.core.rmem_max = 212992 bytes is below the 2621440 bytes "
        "the stream needs (2 frames of 1310720 bytes); fix: sysctl -w net.core.rmem_max=67108864 "
        "net.core.rmem_default=67108864 (deploy/sysctl/60-oms-camera-network.conf)"
    )
    assert socket_buffer_problem(1310720, 212992) == expected
    small = tmp_path / "rmem_max"
    small.write_text("212992\n")
    monkeypatch.setattr(preflight, "RMEM_MAX_PATH", small)
    report = judge_preflight(inputs(needs_socket_buffer=True))
    assert report.problems == (expected,)


def test_preflight_rejects_a_rate_that_is_not_positive() -> None:
    with pytest.raises(ValueError, match=r"^trigger rate must be > 0 Hz, got 0\.0$"):
        judge_preflight(inputs(trigger_rate_hz=0.0))


# -- lifecycle ---------------------------------------------------------------------------


def test_the_lifecycle_refuses_illegal_verbs_by_name() -> None:
    life = Lifecycle("19061234")
    with pytest.raises(
        CameraStateError,
        match=(r"^camera 19061234: cannot start while open \(only while configured\)$"),
    ):
        life.check("start")
    life.advance("configure")
    life.advance("start")
    assert life.state is CameraState.STREAMING
    life.lost()
    with pytest.raises(
        CameraStateError,
        match=r"^camera 19061234: cannot fetch while lost \(only while streaming\)$",
    ):
        life.check("fetch")
    life.check("stop")
    assert life.close() and not life.close()


# -- grab statistics -----------------------------------------------------------------------


def test_summary_counts_gaps_incomplete_frames_and_jitter() -> None:
    period = 33_333_333
    records = [
        FrameRecord(65534, 1_000 + 0 * period, 5_000 + 0 * period, FrameStatus.COMPLETE),
        FrameRecord(65535, 1_000 + 1 * period, 5_000 + 1 * period, FrameStatus.COMPLETE),
        FrameRecord(2, 1_000 + 3 * period, 5_000 + 3 * period, FrameStatus.INCOMPLETE),
        FrameRecord(3, 1_000 + 4 * period, 5_000 + 4 * period, FrameStatus.COMPLETE),
    ]
    summary = summarize(records)
    assert (summary.frames, summary.lost, summary.incomplete) == (4, 1, 1)
    assert summary.fps == pytest.approx(3 / (4 * period / 1e9))
    assert summary.device_jitter_us == pytest.approx(summary.host_jitter_us)
    no_stamps = [dataclasses.replace(r, device_timestamp_ns=None) for r in records]
    assert summarize(no_stamps).device_jitter_us is None


@pytest.mark.parametrize(
    ("ids", "lost"),
    [
        ([65533, 65534, 65535, 1, 2], 0),  # the 16-bit wrap skips 0
        ([65534, 2, 65535, 3], 1),  # 65535 arrived late (out of order); 1 never came
        ([10, 12, 11, 13], 0),  # late, not lost
        ([5, 6, 8], 1),
        ([0, 1, 2, 4], 1),  # a GenTL counter starting at 0
        ([65530, 65535, 70000, 70001], 4468),  # a 64-bit counter passing 65535 does not wrap
    ],
)
def test_count_lost_handles_wraps_and_late_frames(ids: list[int], lost: int) -> None:
    assert count_lost(ids) == lost


def test_the_unwrapper_places_a_late_frame_behind_the_newest() -> None:
    unwrapper = FrameIdUnwrapper()
    assert [unwrapper.unwrap(i) for i in (65534, 65535, 1, 2, 65535, 3)] == [
        65534,
        65535,
        65536,
        65537,
        65535,
        65538,
    ]


def test_the_derived_fake_camera_description_arms_line0() -> None:
    gi = pytest.importorskip("gi")
    try:
        gi.require_version("Aravis", "0.8")
    except ValueError:
        pytest.skip("Aravis 0.8 typelib is absent")
    from gi.repository import Aravis

    from acquisition.cameras.aravis_fake import ARMED_SOURCE_VALUE, derive_genicam_xml

    builtin = Aravis.FakeCamera.new("T").get_genicam_xml()
    xml = derive_genicam_xml(builtin[0] if isinstance(builtin, tuple) else builtin)
    root = ElementTree.fromstring(xml)
    ns = {"g": "http://www.genicam.org/GenApi/Version_1_0"}
    source = root.find("g:Enumeration[@Name='TriggerSource']", ns)
    assert source is not None
    entries = {
        e.get("Name"): int(e.findtext("g:Value", namespaces=ns) or -1)
        for e in source.findall("g:EnumEntry", ns)
    }
    assert entries == {"Line0": ARMED_SOURCE_VALUE, "Software": 0, "Line1": 2}
    names = {el.get("Name") for el in root}
    assert {"ExposureTime", "Gain", "DeviceSerialNumber", "DeviceUserID"} <= names


def test_pixel_views_share_the_buffer_and_keep_12_bit_packed() -> None:
    memory = np.arange(64, dtype=np.uint8)
    mono = pixel_view(memory, CameraSettings(width=8, height=4))
    assert mono.shape == (4, 8) and np.shares_memory(mono, memory)
    rgb = pixel_view(memory, CameraSettings(width=4, height=2, pixel_format=PixelFormat.RGB8))
    assert rgb.shape == (2, 4, 3) and rgb[1, 0].tolist() == [12, 13, 14]
    packed = pixel_view(memory, CameraSettings(width=8, height=4, pixel_format=PixelFormat.MONO12P))
    assert packed.shape == (48,)
    with pytest.raises(
        ValueError, match=(r"^buffer of 63 bytes is shorter than a 16x4 Mono8 image \(64 bytes\)$")
    ):
        pixel_view(memory[:63], CameraSettings(width=16, height=4))
