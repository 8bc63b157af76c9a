"""The camera contract as a reusable test class: every backend passes the same tests.

Subclass ``CameraContract`` in a backend's test module (its name must start with
``Test``) and provide these fixtures there (function or class scope):

``backend``
    a ``CameraBackend`` whose ``discover()`` lists the camera under test.
``camera_serial``
    the serial number of that camera.
``settings``
    valid ``CameraSettings`` for it (an 8-bit pixel format) under which frames arrive
    while ``produce_frames`` is active.
``produce_frames``
    a callable returning a context manager; while it is entered, the started camera
    receives frames (fires trigger pulses; ``contextlib.nullcontext`` for free-run).
``quiet_settings``
    settings under which, outside ``produce_frames``, no frame arrives within 0.5 s of
    ``start`` (a triggered camera without pulses, or free-run at <= 1 fps).

Optional fixtures with defaults here, overridable:

``disconnect``
    a callable that makes the camera vanish (kills the fake device); ``None`` (the
    default) skips the disconnect tests with a reason.
``reconnect``
    a callable that brings a vanished camera back (restarts the fake device), for the
    reopen-after-loss test; ``None`` (the default) skips it.
``shared_user_id``
    ``(backend, user_id, serials)``: a backend on which two devices carry ``user_id``;
    ``None`` (the default) skips the duplicate-user-id test.
``frames_per_test``
    how many frames the streaming tests grab (default 6).

What the contract asks beyond the protocol's signatures: ``pixels`` raises
``FrameReleased`` once the frame left its ``with`` block; ``health()`` returns a frozen
``CameraHealth`` whose counts match what was fetched; ``stop`` from another thread ends
a waiting fetch long before its timeout; a lost camera can be closed, found and
reopened; a user id two devices carry is an error naming both; ``configure`` validates
everything before writing (a refused configuration leaves the previous one in force);
``fetch``/``try_fetch`` before ``start`` or after ``close`` raise a ``CameraError``;
``close`` twice is harmless; a vanished device raises ``DeviceLost`` within
DISCONNECT_BOUND_S and ``stop`` afterwards does not raise; frame ids of consecutive
frames are gap-free (16-bit GigE wrap allowed); device timestamps are all None or all
strictly increasing; host receive times are ``time.monotonic_ns`` values.
"""

from __future__ import annotations

import contextlib
import dataclasses
import itertools
import threading
import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest

from acquisition.cameras.frame_ids import frames_lost_between
from acquisition.cameras.protocol import (
    Camera,
    CameraBackend,
    CameraError,
    CameraHealth,
    CameraNotFound,
    CameraSettings,
    ConfigurationRefused,
    DeviceInfo,
    DeviceLost,
    FetchTimeout,
    Frame,
    FrameReleased,
    FrameStatus,
    PixelFormat,
    PreflightReport,
)

FETCH_TIMEOUT_S = 5.0  # generous: the machine running the tests is shared and loaded
DISCONNECT_BOUND_S = 10.0  # generous bound; the benchmark reports the real figure
ABSENT_SERIAL = "no-such-camera-7f3a"
STOP_WAIT_BOUND_S = 20.0  # a fetch waiting 60 s must end this much sooner once stopped
REOPEN_BOUND_S = 30.0  # a restarted device must be found again within this

EIGHT_BIT_CHANNELS = {PixelFormat.MONO8: 1, PixelFormat.BAYER_RG8: 1, PixelFormat.RGB8: 3}


def expected_shape(settings: CameraSettings) -> tuple[int, ...]:
    channels = EIGHT_BIT_CHANNELS[settings.pixel_format]
    if channels == 1:
        return (settings.height, settings.width)
    return (settings.height, settings.width, channels)


def grab(
    camera: Camera,
    produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
    count: int,
) -> list[tuple[int, int | None, int, FrameStatus, tuple[int, ...], int]]:
    """Fetch ``count`` frames, keeping only their metadata (pixels die with the buffer).

    Returns (frame_id, device_timestamp_ns, host_receive_ns, status, shape, checksum)
    per frame, the checksum taken inside the ``with`` block.
    """
    records = []
    with produce_frames():
        for _ in range(count):
            with camera.fetch(FETCH_TIMEOUT_S) as frame:
                assert isinstance(frame, Frame)
                records.append(
                    (
                        frame.frame_id,
                        frame.device_timestamp_ns,
                        frame.host_receive_ns,
                        frame.status,
                        frame.pixels.shape,
                        int(frame.pixels.sum(dtype=np.uint64)),
                    )
                )
    return records


class CameraContract:
    """Contract tests; see the module docstring for the fixtures a subclass provides."""

    @pytest.fixture
    def disconnect(self) -> Callable[[], None] | None:
        return None

    @pytest.fixture
    def reconnect(self) -> Callable[[], None] | None:
        return None

    @pytest.fixture
    def shared_user_id(self) -> tuple[CameraBackend, str, tuple[str, ...]] | None:
        return None

    @pytest.fixture
    def frames_per_test(self) -> int:
        return 6

    @pytest.fixture
    def camera(self, backend: CameraBackend, camera_serial: str) -> Iterator[Camera]:
        camera = backend.open(camera_serial)
        try:
            yield camera
        finally:
            camera.close()

    # -- discovery and opening ---------------------------------------------------------

    def test_backend_conforms_to_the_protocol(self, backend: CameraBackend) -> None:
        assert isinstance(backend, CameraBackend)
        assert isinstance(backend.name, str) and backend.name

    def test_discover_lists_the_camera(self, backend: CameraBackend, camera_serial: str) -> None:
        found = backend.discover()
        assert all(isinstance(info, DeviceInfo) for info in found)
        assert camera_serial in [info.serial for info in found]
        assert {info.backend for info in found} == {backend.name}

    def test_open_absent_camera_lists_what_was_found(self, backend: CameraBackend) -> None:
        found = backend.discover()
        with pytest.raises(CameraNotFound) as raised:
            backend.open(ABSENT_SERIAL)
        message = str(raised.value)
        assert ABSENT_SERIAL in message
        for info in found:
            assert info.serial in message

    def test_opened_camera_conforms_and_names_itself(
        self, camera: Camera, camera_serial: str
    ) -> None:
        assert isinstance(camera, Camera)
        assert camera.info.serial == camera_serial

    def test_opening_an_open_camera_again_is_an_error(
        self, backend: CameraBackend, camera: Camera, camera_serial: str
    ) -> None:
        with pytest.raises(CameraError, match=rf"{camera_serial}.* is already open"):
            backend.open(camera_serial)

    def test_open_by_user_id(self, backend: CameraBackend, camera_serial: str) -> None:
        info = next(i for i in backend.discover() if i.serial == camera_serial)
        if not info.user_id:
            pytest.skip(f"camera {camera_serial} has no user-defined name")
        camera = backend.open(info.user_id)
        try:
            assert camera.info.serial == camera_serial
        finally:
            camera.close()

    # -- configuration -----------------------------------------------------------------

    def test_out_of_range_setting_is_refused_naming_camera_and_feature(
        self, camera: Camera, camera_serial: str, settings: CameraSettings
    ) -> None:
        with pytest.raises(ConfigurationRefused) as raised:
            camera.configure(dataclasses.replace(settings, height=10**6))
        assert camera_serial in str(raised.value)
        assert "height" in str(raised.value).lower()

    def test_refused_configuration_writes_nothing(
        self,
        camera: Camera,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
    ) -> None:
        camera.configure(settings)
        # a valid width together with an impossible height: neither may reach the device
        narrower = dataclasses.replace(settings, width=settings.width // 2, height=10**6)
        with pytest.raises(ConfigurationRefused):
            camera.configure(narrower)
        camera.start()
        try:
            records = grab(camera, produce_frames, 1)
        finally:
            camera.stop()
        assert records[0][4] == expected_shape(settings)

    # -- streaming ---------------------------------------------------------------------

    def test_frames_carry_the_contract_metadata(
        self,
        camera: Camera,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
        frames_per_test: int,
    ) -> None:
        camera.configure(settings)
        before_ns = time.monotonic_ns()
        camera.start()
        try:
            records = grab(camera, produce_frames, frames_per_test)
        finally:
            camera.stop()
        after_ns = time.monotonic_ns()
        frame_ids = [r[0] for r in records]
        lost = [frames_lost_between(a, b) for a, b in itertools.pairwise(frame_ids)]
        assert lost == [0] * (len(records) - 1), f"frame ids {frame_ids}"
        host_times = [r[2] for r in records]
        assert host_times == sorted(host_times)
        assert before_ns <= host_times[0] and host_times[-1] <= after_ns
        stamps = [r[1] for r in records]
        if stamps[0] is not None:
            assert all(isinstance(s, int) and s > 0 for s in stamps)
            assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
        else:
            assert stamps == [None] * len(stamps)
        assert {r[3] for r in records} == {FrameStatus.COMPLETE}
        assert {r[4] for r in records} == {expected_shape(settings)}

    def test_buffers_are_handed_back_on_leaving_the_with_block(
        self,
        camera: Camera,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
    ) -> None:
        few_buffers = dataclasses.replace(settings, n_buffers=3)
        camera.configure(few_buffers)
        camera.start()
        try:
            # three times more frames than buffers: only works if each one is requeued
            records = grab(camera, produce_frames, 3 * few_buffers.n_buffers + 1)
        finally:
            camera.stop()
        assert len(records) == 10
        assert {r[3] for r in records} == {FrameStatus.COMPLETE}

    def test_try_fetch_returns_none_and_fetch_raises_when_no_frame_comes(
        self, camera: Camera, quiet_settings: CameraSettings
    ) -> None:
        camera.configure(quiet_settings)
        camera.start()
        try:
            # no frame is due within 0.5 s of start
            assert camera.try_fetch(0.0) is None
            with pytest.raises(FetchTimeout):
                camera.fetch(0.05)
        finally:
            camera.stop()

    def test_fetch_before_start_and_after_close_is_an_error(
        self, backend: CameraBackend, camera_serial: str, settings: CameraSettings
    ) -> None:
        camera = backend.open(camera_serial)
        try:
            camera.configure(settings)
            with pytest.raises(CameraError):
                camera.fetch(0.05)
        finally:
            camera.close()
        with pytest.raises(CameraError):
            camera.fetch(0.05)
        camera.close()  # closing twice is harmless

    def test_stop_then_start_again(
        self,
        camera: Camera,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
    ) -> None:
        camera.configure(settings)
        for _ in range(2):
            camera.start()
            try:
                records = grab(camera, produce_frames, 2)
            finally:
                camera.stop()
            assert {r[3] for r in records} == {FrameStatus.COMPLETE}

    def test_close_then_reopen(
        self,
        backend: CameraBackend,
        camera_serial: str,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
    ) -> None:
        for _ in range(2):
            camera = backend.open(camera_serial)
            try:
                camera.configure(settings)
                camera.start()
                records = grab(camera, produce_frames, 2)
                camera.stop()
            finally:
                camera.close()
            assert {r[4] for r in records} == {expected_shape(settings)}

    # -- pre-flight ----------------------------------------------------------------------

    def test_preflight_passes_at_a_slow_trigger_rate(
        self, camera: Camera, camera_serial: str, settings: CameraSettings
    ) -> None:
        camera.configure(settings)
        report = camera.preflight(1.0)
        assert isinstance(report, PreflightReport)
        assert camera_serial in report.camera_id
        assert report.ok, report.problems

    def test_preflight_flags_exposure_longer_than_the_trigger_period(
        self, camera: Camera, settings: CameraSettings
    ) -> None:
        camera.configure(settings)
        too_fast_hz = 2e6 / settings.exposure_us  # period = half the exposure
        report = camera.preflight(too_fast_hz)
        assert not report.ok
        assert any("exposure" in problem.lower() for problem in report.problems), report.problems

    # -- disconnect ----------------------------------------------------------------------

    def test_disconnect_is_raised_as_device_lost(
        self,
        camera: Camera,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
        disconnect: Callable[[], None] | None,
    ) -> None:
        if disconnect is None:
            pytest.skip("this backend's test device cannot be disconnected")
        camera.configure(settings)
        camera.start()
        try:
            grab(camera, produce_frames, 1)
            disconnect()
            deadline = time.monotonic() + DISCONNECT_BOUND_S
            with pytest.raises(DeviceLost), produce_frames():
                while time.monotonic() < deadline:
                    frame = camera.try_fetch(0.1)
                    if frame is not None:
                        frame.release()
        finally:
            camera.stop()

    def test_reopen_after_loss(
        self,
        backend: CameraBackend,
        camera_serial: str,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
        disconnect: Callable[[], None] | None,
        reconnect: Callable[[], None] | None,
    ) -> None:
        if disconnect is None or reconnect is None:
            pytest.skip("this backend's test device cannot be disconnected and brought back")
        camera = backend.open(camera_serial)
        try:
            camera.configure(settings)
            camera.start()
            grab(camera, produce_frames, 1)
            disconnect()
            deadline = time.monotonic() + DISCONNECT_BOUND_S
            with pytest.raises(DeviceLost), produce_frames():
                while time.monotonic() < deadline:
                    frame = camera.try_fetch(0.1)
                    if frame is not None:
                        frame.release()
            assert camera.health().lost
            camera.stop()
        finally:
            camera.close()
        reconnect()
        deadline = time.monotonic() + REOPEN_BOUND_S
        while True:
            try:
                camera = backend.open(camera_serial)
                break
            except CameraError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)
        try:
            camera.configure(settings)
            camera.start()
            records = grab(camera, produce_frames, 2)
            camera.stop()
        finally:
            camera.close()
        assert {r[3] for r in records} == {FrameStatus.COMPLETE}

    # -- frames, health and lifecycle ------------------------------------------------------

    def test_pixels_are_unusable_after_the_with_block(
        self,
        camera: Camera,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
    ) -> None:
        camera.configure(settings)
        camera.start()
        try:
            with produce_frames(), camera.fetch(FETCH_TIMEOUT_S) as frame:
                assert frame.pixels.shape == expected_shape(settings)
            with pytest.raises(
                FrameReleased,
                match=(
                    rf"^camera {frame.camera_id}: frame {frame.frame_id} was released \(its buffer "
                    r"went back to the driver\); copy pixels inside the with block to keep them$"
                ),
            ):
                frame.pixels  # noqa: B018 - the read itself must fail
            assert frame.released and frame.frame_id >= 0  # metadata stays readable
        finally:
            camera.stop()

    def test_health_is_a_frozen_snapshot_of_what_was_delivered(
        self,
        camera: Camera,
        camera_serial: str,
        settings: CameraSettings,
        produce_frames: Callable[[], contextlib.AbstractContextManager[None]],
        frames_per_test: int,
    ) -> None:
        before = camera.health()
        assert isinstance(before, CameraHealth)
        assert (before.frames_delivered, before.frames_lost, before.frames_incomplete) == (0, 0, 0)
        assert before.last_frame_id is None and before.last_frame_host_ns is None
        assert not before.streaming and not before.lost
        camera.configure(settings)
        camera.start()
        try:
            records = grab(camera, produce_frames, frames_per_test)
            during = camera.health()
        finally:
            camera.stop()
        after = camera.health()
        assert during.camera_id == camera_serial and during.streaming and not after.streaming
        assert during.frames_delivered == after.frames_delivered == frames_per_test
        assert during.frames_lost == 0 and during.frames_incomplete == 0
        assert during.last_frame_id == records[-1][0]
        assert during.last_frame_host_ns == records[-1][2]
        for value, kind in ((during.temperature_c, float), (during.link_speed_mbps, float),
                            (during.packet_resends, int)):  # fmt: skip
            assert value is None or isinstance(value, kind), (value, kind)
        with pytest.raises(dataclasses.FrozenInstanceError):
            during.frames_lost = 1  # type: ignore[misc]

    def test_stop_from_another_thread_ends_a_waiting_fetch(
        self, camera: Camera, quiet_settings: CameraSettings
    ) -> None:
        camera.configure(quiet_settings)
        camera.start()
        fetching = threading.Event()
        outcome: list[object] = []

        def wait_for_a_frame() -> None:
            fetching.set()
            try:
                outcome.append(camera.try_fetch(60.0))
            except CameraError as exc:
                outcome.append(exc)

        waiter = threading.Thread(target=wait_for_a_frame, name="contract fetch")
        waiter.start()
        try:
            assert fetching.wait(FETCH_TIMEOUT_S)
            time.sleep(0.3)  # let it settle into its wait
            camera.stop()
            waiter.join(STOP_WAIT_BOUND_S)
            assert not waiter.is_alive(), "stop did not end the fetch waiting in another thread"
        finally:
            if waiter.is_alive():
                camera.close()
                waiter.join()
        assert len(outcome) == 1
        assert outcome[0] is None or isinstance(outcome[0], CameraError), outcome

    def test_a_user_id_two_devices_carry_is_an_error_naming_both(
        self, shared_user_id: tuple[CameraBackend, str, tuple[str, ...]] | None
    ) -> None:
        if shared_user_id is None:
            pytest.skip("this backend's test devices have no user-defined name to share")
        backend, user_id, serials = shared_user_id
        with pytest.raises(CameraError) as raised:
            backend.open(user_id)
        message = str(raised.value)
        assert f"user id {user_id!r} is carried by {len(serials)} devices" in message
        for serial in serials:
            assert serial in message
