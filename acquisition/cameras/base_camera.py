"""The one path every backend's camera takes; a backend supplies only its device parts.

``BaseCamera`` owns the lifecycle, the lock, timeouts, frame accounting for
``health()`` and the guarantees of the contract: every verb is checked against the
state machine under one lock (so no backend forgets it in ``configure``), a fetch waits
in slices of at most ``FETCH_SLICE_S`` with the lock released in between (so ``stop``
from another thread never waits out a fetch timeout), and ``close`` always tells the
backend the serial is free, even when stopping or destroying the device raised.

The lock is taken through a turnstile: Python's locks are not fair, and a fetch loop that
re-takes the lock the moment it lets go of it kept ``health()`` from the daemon's
telemetry thread waiting for many slices (86 ms median a read at 5 Hz). A thread that
asks for the lock now gets it before the fetch's next slice.

A backend implements the ``_device_*`` hooks: write a configuration, gather pre-flight
inputs, start and stop the stream, pop one frame within a short wait, read health
features, release the device. ``match_device`` is the shared open-by-serial-or-user-id.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager

from acquisition.cameras.health import FrameAccounting
from acquisition.cameras.lifecycle import CameraState, Lifecycle
from acquisition.cameras.preflight import PreflightInputs, judge_preflight
from acquisition.cameras.protocol import (
    CameraError,
    CameraHealth,
    CameraSettings,
    DeviceInfo,
    DeviceLost,
    FetchTimeout,
    Frame,
    PreflightReport,
)

log = logging.getLogger(__name__)

FETCH_SLICE_S = 0.05  # the longest the lock is held by a waiting fetch


class DeviceHealth:
    """What a device reports about itself; None where it has no such feature."""

    __slots__ = ("link_speed_mbps", "packet_resends", "temperature_c")

    def __init__(
        self,
        packet_resends: int | None = None,
        temperature_c: float | None = None,
        link_speed_mbps: float | None = None,
    ) -> None:
        self.packet_resends = packet_resends
        self.temperature_c = temperature_c
        self.link_speed_mbps = link_speed_mbps


def check_timeout(label: str, timeout_s: float) -> float:
    """A fetch timeout must be a finite number of seconds >= 0."""
    if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not (
        math.isfinite(timeout_s) and timeout_s >= 0
    ):
        raise ValueError(f"{label}: fetch timeout_s must be a finite number >= 0, got {timeout_s!r}")
    return float(timeout_s)


class BaseCamera(ABC):
    """A ``Camera``: the shared lifecycle around a backend's device hooks."""

    def __init__(
        self,
        info: DeviceInfo,
        *,
        label: str | None = None,
        lifecycle_id: str | None = None,
        on_close: Callable[[str], None] | None = None,
    ) -> None:
        self._info = info
        # how messages name the camera ("camera X", "sim camera X (cam_1)")
        self._label = label if label is not None else f"camera {info.serial}"
        self._life = Lifecycle(lifecycle_id if lifecycle_id is not None else info.serial)
        self._lock = threading.RLock()
        self._turnstile = threading.Lock()  # held only while waiting for _lock: first come, first served
        self._owner: int | None = None  # thread holding _lock (a nested verb skips the turnstile)
        self._settings: CameraSettings | None = None
        self._accounting = FrameAccounting()
        self._on_close = on_close

    @contextmanager
    def _locked(self) -> Iterator[None]:
        """Hold the camera's lock, queueing fairly behind threads that asked before."""
        me = threading.get_ident()
        if self._owner == me:  # nested in a verb of this thread: it already holds the lock
            with self._lock:
                yield
            return
        with self._turnstile:
            self._lock.acquire()
        self._owner = me
        try:
            yield
        finally:
            self._owner = None
            self._lock.release()

    # -- the device hooks ---------------------------------------------------------------

    @abstractmethod
    def _device_configure(self, settings: CameraSettings) -> None:
        """Validate everything, then write; raise ConfigurationRefused with nothing written."""

    @abstractmethod
    def _device_preflight(self, settings: CameraSettings, trigger_rate_hz: float) -> PreflightInputs: ...

    @abstractmethod
    def _device_start(self, settings: CameraSettings) -> None: ...

    @abstractmethod
    def _device_stop(self, lost: bool) -> None:
        """End the stream (``lost``: the device is gone; only local resources to free)."""

    @abstractmethod
    def _device_pop(self, timeout_s: float) -> Frame | None:
        """One frame within ``timeout_s`` (<= FETCH_SLICE_S), or None; raise DeviceLost."""

    @abstractmethod
    def _device_health(self) -> DeviceHealth: ...

    @abstractmethod
    def _device_close(self, state: CameraState) -> None:
        """Release the device; ``state`` is the one close found (STREAMING: stop first)."""

    def _lost_error(self, verb: str) -> DeviceLost:
        return DeviceLost(f"{self._label} was lost: cannot {verb}; close and reopen it")

    # -- the Camera protocol ------------------------------------------------------------

    @property
    def info(self) -> DeviceInfo:
        return self._info

    @property
    def state(self) -> CameraState:
        return self._life.state

    def _check(self, verb: str) -> None:
        """DeviceLost once lost, CameraStateError where ``verb`` is illegal now. Hold the lock."""
        if self._life.state is CameraState.LOST:
            raise self._lost_error(verb)
        self._life.check(verb)

    def configure(self, settings: CameraSettings) -> None:
        with self._locked():
            self._check("configure")
            self._device_configure(settings)
            self._settings = settings
            self._life.advance("configure")

    def preflight(self, trigger_rate_hz: float) -> PreflightReport:
        with self._locked():
            self._check("preflight")
            settings = self._settings
            assert settings is not None  # configured, by the lifecycle check
            inputs = self._device_preflight(settings, trigger_rate_hz)
        return judge_preflight(inputs)

    def start(self) -> None:
        with self._locked():
            self._check("start")
            settings = self._settings
            assert settings is not None  # the lifecycle allows start only once configured
            self._device_start(settings)
            self._accounting.start_acquisition()
            self._life.advance("start")

    def stop(self) -> None:
        """Stop acquiring (legal once lost, too); a fetch waiting in another thread ends."""
        with self._locked():
            self._life.check("stop")
            state = self._life.state
            try:
                if state in (CameraState.STREAMING, CameraState.LOST):
                    self._device_stop(lost=state is CameraState.LOST)
            finally:
                self._life.advance("stop")

    def fetch(self, timeout_s: float) -> Frame:
        frame = self.try_fetch(timeout_s)
        if frame is None:
            raise FetchTimeout(f"{self._label}: no frame within {timeout_s:g} s")
        return frame

    def try_fetch(self, timeout_s: float = 0.0) -> Frame | None:
        deadline = time.monotonic() + check_timeout(self._label, timeout_s)
        while True:
            with self._locked():
                self._check("fetch")
                wait_s = min(max(deadline - time.monotonic(), 0.0), FETCH_SLICE_S)
                try:
                    frame = self._device_pop(wait_s)
                except DeviceLost:
                    self._life.lost()
                    raise
                if frame is not None:
                    self._accounting.record(frame.frame_id, frame.status, frame.host_receive_ns)
                    return frame
            if time.monotonic() >= deadline:
                return None

    def health(self) -> CameraHealth:
        with self._locked():
            state = self._life.state
            device = DeviceHealth() if state in (CameraState.LOST, CameraState.CLOSED) else self._read_device_health()
            accounting = self._accounting
            return CameraHealth(
                camera_id=self._info.serial,
                streaming=state is CameraState.STREAMING,
                lost=state is CameraState.LOST,
                frames_delivered=accounting.delivered,
                frames_lost=accounting.lost,
                frames_incomplete=accounting.incomplete,
                packet_resends=device.packet_resends,
                temperature_c=device.temperature_c,
                link_speed_mbps=device.link_speed_mbps,
                last_frame_id=accounting.last_frame_id,
                last_frame_host_ns=accounting.last_frame_host_ns,
            )

    def _read_device_health(self) -> DeviceHealth:
        try:
            return self._device_health()
        except CameraError as exc:  # a health read must not take the camera down
            log.warning("%s: reading device health failed: %s", self._label, exc)
            return DeviceHealth()

    def close(self) -> None:
        with self._locked():
            state = self._life.state
            if not self._life.close():
                return
            try:
                self._device_close(state)
            finally:
                if self._on_close is not None:
                    self._on_close(self._info.serial)


def match_device(found: Sequence[DeviceInfo], serial_or_user_id: str, backend: str) -> DeviceInfo | None:
    """The device whose serial (first) or user id is ``serial_or_user_id``; None if none.

    Two devices with that user id (and neither with it as serial) is an error naming both:
    opening "the first" would be a coin toss between two cameras of the rig.
    """
    by_serial = [info for info in found if info.serial == serial_or_user_id]
    if by_serial:
        return by_serial[0]
    by_user_id = [info for info in found if info.user_id and info.user_id == serial_or_user_id]
    if len(by_user_id) > 1:
        serials = ", ".join(info.serial for info in by_user_id)
        raise CameraError(
            f"{backend} backend: user id {serial_or_user_id!r} is carried by {len(by_user_id)} "
            f"devices (serials {serials}); give each camera its own DeviceUserID or open it by serial"
        )
    return by_user_id[0] if by_user_id else None
