"""The Aravis backend: GigE Vision (and USB3 Vision) cameras through libaravis 0.8.

Frames land in NumPy arrays this backend allocates and hands to Aravis as preallocated
buffers, so ``Frame.pixels`` is a view of the very memory the stream thread wrote
(zero-copy, valid until the ``with`` block requeues the buffer). A GigE camera that
stops sending is probed with a GVCP read from our own socket: no answer means
DeviceLost within a few hundred milliseconds, where Aravis's heartbeat takes seconds.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import gi
import numpy as np

try:
    gi.require_version("Aravis", "0.8")
except ValueError as exc:  # the typelib (gir1.2-aravis-0.8) is absent: an import failure
    raise ImportError(f"Aravis 0.8 GObject introspection data is not installed: {exc}") from exc
from gi.repository import Aravis, GLib

from acquisition.cameras import gvcp
from acquisition.cameras.aravis_features import AravisFeatureAccess
from acquisition.cameras.base_camera import BaseCamera, DeviceHealth, match_device
from acquisition.cameras.genicam_features import (
    EXPOSURE_FEATURES,
    FeatureKind,
    apply_plan,
    plan_configuration,
    read_optional,
)
from acquisition.cameras.lifecycle import CameraState
from acquisition.cameras.pixels import image_size_bytes, pixel_view
from acquisition.cameras.preflight import (
    PreflightInputs,
    socket_buffer_limit_bytes,
    socket_buffer_problem,
)
from acquisition.cameras.protocol import (
    CameraError,
    CameraNotFound,
    CameraSettings,
    DeviceInfo,
    DeviceLost,
    Frame,
    FrameStatus,
    IncompleteFrame,
)

log = logging.getLogger(__name__)

PROBE_AFTER_QUIET_S = 0.2  # probe the device when no frame came for this long
PROBE_TIMEOUT_S = 0.15
PROBE_FAILURES_FOR_LOSS = 2  # one lost UDP datagram must not end a session
STATUS_OF_BUFFER = {
    Aravis.BufferStatus.SUCCESS: FrameStatus.COMPLETE,
    Aravis.BufferStatus.SIZE_MISMATCH: FrameStatus.CORRUPT,
    Aravis.BufferStatus.WRONG_PACKET_ID: FrameStatus.CORRUPT,
}  # every other status (missing packets, timeout, aborted, ...) is INCOMPLETE


class _Stream:
    """One acquisition's stream and the NumPy memory behind its buffers."""

    def __init__(self, camera: Aravis.Camera, settings: CameraSettings) -> None:
        self.stream = camera.create_stream(None, None)
        payload = camera.get_payload()
        self.views: dict[int, np.ndarray] = {}
        self.buffers: list[Aravis.Buffer] = []  # strong references keep wrapper identity
        self._memory: list[np.ndarray] = []
        for _ in range(settings.n_buffers):
            memory = np.empty(payload, dtype=np.uint8)
            buffer = Aravis.Buffer.new(payload, memory.ctypes.data)
            self._memory.append(memory)
            self.buffers.append(buffer)
            self.views[id(buffer)] = pixel_view(memory, settings)
            self.stream.push_buffer(buffer)
        self.open = True

    def requeue(self, buffer: Aravis.Buffer) -> None:
        if self.open:  # after stop the stream is gone; its buffers die with it
            self.stream.push_buffer(buffer)

    def info(self, name: str) -> int:
        return int(self.stream.get_info_uint64_by_name(name))


class AravisCamera(BaseCamera):
    """One camera opened through Aravis: only the Aravis parts; the path is BaseCamera's."""

    def __init__(self, camera: Aravis.Camera, info: DeviceInfo, strict_frames: bool,
                 packet_socket: bool = True, on_close: Callable[[str], None] | None = None) -> None:
        super().__init__(info, on_close=on_close)
        self._camera = camera
        self._strict = strict_frames
        self._is_gige = bool(camera.is_gv_device())
        if self._is_gige and not packet_socket:
            # Aravis receives through a packet socket where it may (root, CAP_NET_RAW);
            # without, through a UDP socket: rmem_max then matters
            camera.gv_set_stream_options(Aravis.GvStreamOption.PACKET_SOCKET_DISABLED)
        self._access = AravisFeatureAccess(camera.get_device())
        self._plan_notes: tuple[str, ...] = ()  # settings the device could not honour
        self._stream: _Stream | None = None
        self._control_lost = threading.Event()
        self._signal_id = camera.get_device().connect("control-lost", self._on_control_lost)
        self._realtime_offset_ns = 0
        self._last_sign_of_life = time.monotonic()
        self._failed_probes = 0

    def _on_control_lost(self, _device: Aravis.Device) -> None:
        # called on Aravis's heartbeat thread: only flag it, fetch raises
        self._control_lost.set()

    def _lost_error(self, verb: str) -> DeviceLost:
        return DeviceLost(f"camera {self._info.serial} at {self._info.address} was lost")

    # -- the device hooks ---------------------------------------------------------------

    def _device_configure(self, settings: CameraSettings) -> None:
        plan = plan_configuration(self._info.serial, settings, self._access, self._is_gige)
        apply_plan(self._info.serial, plan, self._access, (GLib.Error,))
        self._plan_notes = tuple(plan.notes)

    def _device_preflight(self, settings: CameraSettings, trigger_rate_hz: float) -> PreflightInputs:
        access = self._access
        max_rate = None
        if access.kind("AcquisitionFrameRate") is FeatureKind.FLOAT:
            max_rate = access.float_range("AcquisitionFrameRate")[1]
        health = self._device_health()
        return PreflightInputs(
            camera_id=self._info.serial,
            trigger_rate_hz=trigger_rate_hz,
            payload_bytes=image_size_bytes(settings),
            exposure_us=read_optional(access, EXPOSURE_FEATURES),
            readout_us=read_optional(access, ("SensorReadoutTime",)),
            max_frame_rate_hz=max_rate,
            link_speed_bps=None if health.link_speed_mbps is None else health.link_speed_mbps * 1e6,
            temperature_c=health.temperature_c,
            packet_resends=health.packet_resends,
            needs_socket_buffer=self._is_gige,
            notes=self._plan_notes,
        )

    def _device_start(self, settings: CameraSettings) -> None:
        if self._is_gige:
            problem = socket_buffer_problem(int(self._camera.get_payload()), socket_buffer_limit_bytes())
            if problem:
                log.warning("camera %s: %s", self._info.serial, problem)
        try:
            self._stream = _Stream(self._camera, settings)
            self._realtime_offset_ns = time.time_ns() - time.monotonic_ns()
            self._camera.start_acquisition()
        except GLib.Error as exc:
            self._close_stream()
            raise CameraError(f"camera {self._info.serial}: could not start streaming: {exc.message}") from exc
        self._last_sign_of_life = time.monotonic()
        self._failed_probes = 0

    def _device_stop(self, lost: bool) -> None:
        try:
            if not lost:
                self._camera.stop_acquisition()
        except GLib.Error as exc:  # the device may be gone; the stream still has to go
            log.warning("camera %s: AcquisitionStop failed: %s", self._info.serial, exc.message)
        finally:
            self._close_stream()

    def _close_stream(self) -> None:
        if self._stream is not None:
            self._stream.open = False
            self._stream = None  # unreferenced: Aravis joins its receive thread

    def _device_pop(self, timeout_s: float) -> Frame | None:
        stream = self._stream
        assert stream is not None  # streaming
        now = time.monotonic()
        wait_s = min(timeout_s, self._last_sign_of_life + PROBE_AFTER_QUIET_S - now)
        buffer = stream.stream.timeout_pop_buffer(max(0, int(wait_s * 1e6)))
        if buffer is not None:
            self._last_sign_of_life = time.monotonic()
            self._failed_probes = 0
            return self._to_frame(stream, buffer)
        self._check_alive()
        return None

    def _check_alive(self) -> None:
        """Raise DeviceLost when the device stopped answering; called when the stream is quiet."""
        if self._control_lost.is_set():
            self._lose("Aravis reported the control connection lost")
        if not self._is_gige or time.monotonic() - self._last_sign_of_life < PROBE_AFTER_QUIET_S:
            return
        controlled = gvcp.someone_controls(self._info.address, PROBE_TIMEOUT_S)
        if controlled:
            self._last_sign_of_life = time.monotonic()  # quiet but alive (no trigger pulses)
            self._failed_probes = 0
            return
        if controlled is False:  # it answers, but nobody holds it: it rebooted or timed us out
            self._lose("the device answers but no longer has us in control (rebooted?)")
        self._failed_probes += 1
        if self._failed_probes >= PROBE_FAILURES_FOR_LOSS:
            self._lose(f"no frame and no answer to {self._failed_probes} GVCP reads")

    def _lose(self, why: str) -> None:
        raise DeviceLost(f"camera {self._info.serial} at {self._info.address} is lost: {why}")

    def _to_frame(self, stream: _Stream, buffer: Aravis.Buffer) -> Frame:
        settings = self._settings
        assert settings is not None
        status = STATUS_OF_BUFFER.get(buffer.get_status(), FrameStatus.INCOMPLETE)
        frame_id = int(buffer.get_frame_id())
        if status is not FrameStatus.COMPLETE and self._strict:
            stream.requeue(buffer)
            raise IncompleteFrame(f"camera {self._info.serial}: frame {frame_id} is {status.value}")
        received = int(buffer.get_system_timestamp())
        host_ns = received - self._realtime_offset_ns if received else time.monotonic_ns()
        frame = Frame(
            camera_id=self._info.serial,
            frame_id=frame_id,
            device_timestamp_ns=int(buffer.get_timestamp()) or None,
            host_receive_ns=host_ns,
            status=status,
            pixels=stream.views[id(buffer)],
            pixel_format=settings.pixel_format,
        )
        frame.bind_release(lambda: stream.requeue(buffer))
        return frame

    def _device_health(self) -> DeviceHealth:
        access = self._access
        stream = self._stream
        try:
            return DeviceHealth(
                packet_resends=None if stream is None or not self._is_gige else stream.info("n_resent_packets"),
                temperature_c=read_optional(access, ("DeviceTemperature",)),
                link_speed_mbps=read_optional(access, ("GevLinkSpeed",)),  # Mbit/s
            )
        except GLib.Error as exc:
            raise CameraError(f"camera {self._info.serial}: reading health features failed: {exc.message}") from exc

    def _device_close(self, state: CameraState) -> None:
        try:
            if state is CameraState.STREAMING:  # not when LOST: nobody would answer
                try:
                    self._camera.stop_acquisition()
                except GLib.Error as exc:
                    log.warning("camera %s: AcquisitionStop failed at close: %s", self._info.serial, exc.message)
        finally:
            self._close_stream()
            device = self._camera.get_device()
            device.disconnect(self._signal_id)
            if self._is_gige and state is not CameraState.LOST:
                # explicitly: a traceback cycle may keep the device object alive past close
                try:
                    device.leave_control()
                except GLib.Error as exc:
                    log.warning("camera %s: leaving control failed: %s", self._info.serial, exc.message)
            # drop every reference: the last one gone, Aravis releases control of the device
            # (for a lost device its GVCP retries take a few seconds; nothing to be done)
            # (the lifecycle refuses every verb once closed, so nothing reads them again)
            del self._camera, self._access


INTERFACES = {"GigEVision": Aravis.GvInterface, "USB3Vision": Aravis.UvInterface}


class AravisBackend:
    """Cameras Aravis discovers on the chosen transports (GigE Vision, USB3 Vision)."""

    name = "aravis"

    def __init__(self, strict_frames: bool = False, packet_socket: bool = True,
                 interfaces: tuple[str, ...] = ("GigEVision", "USB3Vision")) -> None:
        unknown = [i for i in interfaces if i not in INTERFACES]
        if unknown or not interfaces:
            raise ValueError(
                f"aravis interfaces must be among {', '.join(INTERFACES)}, got {list(interfaces)!r}"
            )
        self.strict_frames = strict_frames  # raise IncompleteFrame instead of delivering one
        self.packet_socket = packet_socket  # False: always the UDP socket (as without root)
        # only the named transports are touched (USB3 Vision starts libusb and its thread)
        self.interfaces = tuple(interfaces)
        self._known: list[tuple[DeviceInfo, str, str]] = []  # last discovery: info, interface, id
        self._open: dict[str, AravisCamera] = {}  # serial -> camera opened and not yet closed
        self._lock = threading.Lock()

    def discover(self) -> list[DeviceInfo]:
        self._known = []
        for interface_name in self.interfaces:
            interface = INTERFACES[interface_name].get_instance()
            interface.update_device_list()
            for index in range(interface.get_n_devices()):
                address = interface.get_device_address(index) or ""
                is_gige = interface_name == "GigEVision"
                user_id = (gvcp.read_user_name(address) or "") if is_gige and address else ""
                device_id = interface.get_device_id(index)
                info = DeviceInfo(
                    backend=self.name,
                    serial=interface.get_device_serial_nbr(index) or "",
                    model=interface.get_device_model(index) or "",
                    vendor=interface.get_device_vendor(index) or "",
                    user_id=user_id,
                    address=address or device_id,
                )
                self._known.append((info, interface_name, address if is_gige and address else device_id))
        return [info for info, _, _ in self._known]

    def _match(self, serial_or_user_id: str) -> tuple[DeviceInfo, str, str] | None:
        info = match_device([k[0] for k in self._known], serial_or_user_id, self.name)
        return None if info is None else next(k for k in self._known if k[0] is info)

    def open(self, serial_or_user_id: str) -> AravisCamera:
        """Open by serial or user id; a camera seen by the last discovery opens directly,
        and one that cannot be opened from there (it was lost, replugged, renumbered) is
        discovered afresh once, while the others stream."""
        known = self._match(serial_or_user_id)  # discovery costs a 1 s broadcast: reuse it
        if known is not None:
            self._refuse_if_open(known[0])
            try:
                return self._open_known(known)
            except CameraError:
                log.info("aravis backend: %s did not open from the last discovery; discovering again",
                         known[0].serial)
        found = self.discover()
        known = self._match(serial_or_user_id)
        if known is None:
            listing = ", ".join(f"{i.serial} ({i.model} at {i.address})" for i in found) or "none"
            raise CameraNotFound(
                f"aravis backend: no camera with serial or user id {serial_or_user_id!r}; found: {listing}"
            )
        self._refuse_if_open(known[0])
        return self._open_known(known)

    def _refuse_if_open(self, info: DeviceInfo) -> None:
        with self._lock:
            if info.serial in self._open:
                raise CameraError(f"aravis backend: camera {info.serial} is already open")

    def _open_known(self, known: tuple[DeviceInfo, str, str]) -> AravisCamera:
        info, interface_name, device_id = known
        try:
            device = INTERFACES[interface_name].get_instance().open_device(device_id)
            camera = Aravis.Camera.new_with_device(device)
        except GLib.Error as exc:
            self._known = []  # stale: discover again next time
            raise CameraError(
                f"aravis backend: could not open camera {info.serial} at {info.address}: {exc.message}"
            ) from exc
        opened = AravisCamera(camera, info, self.strict_frames, self.packet_socket, on_close=self._closed)
        with self._lock:
            self._open[info.serial] = opened
        return opened

    def _closed(self, serial: str) -> None:
        with self._lock:
            self._open.pop(serial, None)

    def close(self) -> None:
        """Close every camera still open through this backend."""
        with self._lock:
            cameras = list(self._open.values())
        for camera in cameras:
            camera.close()
        self._known = []
