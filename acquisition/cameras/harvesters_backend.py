"""The harvesters backend: any GenTL producer (.cti) through harvesters and genicam.

The producer comes from the rig's settings (``cti_paths``) or, as GenTL consumers
conventionally find it, from every ``*.cti`` in the folders of GENICAM_GENTL64_PATH.
Pixels are a NumPy view of the producer's buffer (zero-copy), valid inside ``with``.
"""

from __future__ import annotations

import logging
import os
import pathlib
import time
from collections.abc import Callable, Sequence

import numpy as np
from genicam import genapi, gentl
from harvesters.core import Buffer, Harvester, ImageAcquirer
from harvesters.core import DeviceInfo as HarvestersDeviceInfo

from acquisition.cameras.base_camera import BaseCamera, DeviceHealth, match_device
from acquisition.cameras.genicam_features import (
    EXPOSURE_FEATURES,
    FeatureKind,
    FeatureValue,
    apply_plan,
    plan_configuration,
    read_optional,
)
from acquisition.cameras.lifecycle import CameraState
from acquisition.cameras.pixels import image_size_bytes, pixel_view
from acquisition.cameras.preflight import PreflightInputs
from acquisition.cameras.protocol import (
    CameraError,
    CameraNotFound,
    CameraSettings,
    DeviceInfo,
    DeviceLost,
    Frame,
    FrameStatus,
)

log = logging.getLogger(__name__)

GENTL_PATH_VARIABLE = "GENICAM_GENTL64_PATH"
_GENICAM_ERRORS = (genapi.GenericException, gentl.GenericException)
MIN_WAIT_S = 1e-4  # harvesters waits forever on a timeout of 0
NODE_KINDS: tuple[tuple[type, FeatureKind], ...] = (
    (genapi.IInteger, FeatureKind.INTEGER),
    (genapi.IFloat, FeatureKind.FLOAT),
    (genapi.IEnumeration, FeatureKind.ENUMERATION),
    (genapi.IBoolean, FeatureKind.BOOLEAN),
    (genapi.ICommand, FeatureKind.COMMAND),
    (genapi.IString, FeatureKind.STRING),
)


def producers_from_environment() -> list[pathlib.Path]:
    """Every .cti in the folders listed by GENICAM_GENTL64_PATH (os.pathsep-separated)."""
    folders = [f for f in os.environ.get(GENTL_PATH_VARIABLE, "").split(os.pathsep) if f]
    return sorted(p for folder in folders for p in pathlib.Path(folder).glob("*.cti"))


class NodeMapAccess:
    """``FeatureAccess`` over a genicam node map."""

    def __init__(self, node_map: genapi.NodeMap) -> None:
        self.node_map = node_map

    def _node(self, name: str) -> object | None:
        try:
            node = self.node_map.get_node(name)
        except genapi.LogicalErrorException:  # "Node not existing"
            return None
        return node if genapi.is_available(node) else None

    def kind(self, name: str) -> FeatureKind | None:
        node = self._node(name)
        if node is None:
            return None
        return next((kind for cls, kind in NODE_KINDS if isinstance(node, cls)), None)

    def int_range(self, name: str) -> tuple[int, int, int]:
        node = self.node_map.get_node(name)
        return int(node.min), int(node.max), int(node.inc)

    def float_range(self, name: str) -> tuple[float, float]:
        node = self.node_map.get_node(name)
        return float(node.min), float(node.max)

    def enum_entries(self, name: str) -> tuple[str, ...]:
        node = self.node_map.get_node(name)
        return tuple(e.symbolic for e in node.entries if genapi.is_available(e))

    def read(self, name: str) -> FeatureValue:
        return self.node_map.get_node(name).value

    def write(self, name: str, value: FeatureValue) -> None:
        self.node_map.get_node(name).value = value


class HarvestersCamera(BaseCamera):
    """One device opened through a GenTL producer: only the GenTL parts; the path is BaseCamera's."""

    def __init__(self, acquirer: ImageAcquirer, info: DeviceInfo, on_close: Callable[[str], None]) -> None:
        super().__init__(info, on_close=on_close)
        self._acquirer = acquirer
        self._access = NodeMapAccess(acquirer.remote_device.node_map)
        self._plan_notes: tuple[str, ...] = ()  # settings the device could not honour

    def _lost_error(self, verb: str) -> DeviceLost:
        return DeviceLost(f"camera {self._info.serial} was lost")

    # -- the device hooks ---------------------------------------------------------------

    def _device_configure(self, settings: CameraSettings) -> None:
        plan = plan_configuration(self._info.serial, settings, self._access, is_gige=False)
        apply_plan(self._info.serial, plan, self._access, _GENICAM_ERRORS)
        self._acquirer.num_buffers = max(settings.n_buffers, self._acquirer.min_num_buffers)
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
            notes=self._plan_notes,
        )

    def _device_start(self, settings: CameraSettings) -> None:
        try:
            self._acquirer.start()
        except gentl.GenericException as exc:
            raise CameraError(f"camera {self._info.serial}: could not start streaming: {exc}") from exc

    def _device_stop(self, lost: bool) -> None:
        try:
            self._acquirer.stop()
        except gentl.GenericException as exc:
            if not lost:
                raise CameraError(f"camera {self._info.serial}: could not stop: {exc}") from exc
            log.warning("camera %s: stopping the lost device failed: %s", self._info.serial, exc)

    def _device_pop(self, timeout_s: float) -> Frame | None:
        try:
            buffer = self._acquirer.try_fetch(timeout=max(timeout_s, MIN_WAIT_S))
        except gentl.GenericException as exc:
            raise DeviceLost(f"camera {self._info.serial} stopped delivering: {exc}") from exc
        host_ns = time.monotonic_ns()
        if buffer is None:
            return None
        return self._to_frame(buffer, host_ns)

    def _to_frame(self, buffer: Buffer, host_ns: int) -> Frame:
        settings = self._settings
        assert settings is not None
        component = buffer.payload.components[0]
        data: np.ndarray = component.data.reshape(-1)  # a view of the producer's buffer
        status = FrameStatus.COMPLETE
        if (component.width, component.height) != (settings.width, settings.height) or \
                data.size != image_size_bytes(settings):
            status = FrameStatus.CORRUPT  # not what was configured: hand out the raw bytes
            pixels = data
        else:
            pixels = pixel_view(data, settings)
        stamp = self._timestamp_ns(buffer)
        frame = Frame(
            camera_id=self._info.serial,
            frame_id=int(buffer.module.frame_id),
            device_timestamp_ns=stamp or None,  # 0: the producer has no timestamps
            host_receive_ns=host_ns,
            status=status,
            pixels=pixels,
            pixel_format=settings.pixel_format,
        )
        frame.bind_release(buffer.queue)
        return frame

    def _timestamp_ns(self, buffer: Buffer) -> int:
        """The device timestamp in ns; 0 where the producer has none (as viky)."""
        module = buffer.module
        try:
            return int(module.timestamp_ns)
        except gentl.GenericException:
            pass  # not every producer converts to ns: fall back to ticks
        try:
            ticks = int(module.timestamp)
            tick_hz = int(self._acquirer.device.module.timestamp_frequency)
        except gentl.GenericException:
            return 0
        return ticks * 1_000_000_000 // tick_hz if tick_hz else 0

    def _device_health(self) -> DeviceHealth:
        try:
            link = read_optional(self._access, ("DeviceLinkSpeed",))  # bytes/s in SFNC
            temperature = read_optional(self._access, ("DeviceTemperature",))
        except _GENICAM_ERRORS as exc:
            raise CameraError(f"camera {self._info.serial}: reading health features failed: {exc}") from exc
        return DeviceHealth(
            packet_resends=None,  # GenTL has no standard stream counter for it
            temperature_c=temperature,
            link_speed_mbps=None if link is None else link * 8 / 1e6,
        )

    def _device_close(self, state: CameraState) -> None:
        # destroy even when stop raised: a half-closed acquirer keeps the device claimed
        try:
            if state is not CameraState.LOST and self._acquirer.is_acquiring():
                self._acquirer.stop()
        except _GENICAM_ERRORS as exc:
            log.warning("camera %s: stopping at close failed: %s", self._info.serial, exc)
        finally:
            self._acquirer.destroy()


class HarvestersBackend:
    """Cameras behind GenTL producers; one Harvester holds the producers for all of them."""

    name = "harvesters"

    def __init__(self, cti_paths: Sequence[str | os.PathLike[str]] | None = None) -> None:
        paths = [pathlib.Path(p) for p in cti_paths] if cti_paths else producers_from_environment()
        if not paths:
            raise CameraError(
                f"harvesters backend: no GenTL producer: none given (.cti files), and none in "
                f"the folders of {GENTL_PATH_VARIABLE}"
            )
        missing = [str(p) for p in paths if not p.is_file()]
        if missing:
            raise CameraError(f"harvesters backend: GenTL producer not found: {', '.join(missing)}")
        self.cti_paths = paths
        self._harvester = Harvester()
        for path in paths:
            self._harvester.add_file(str(path))
        self._open: dict[str, HarvestersCamera] = {}  # serial -> camera not yet closed
        self._refresh()

    def _refresh(self) -> None:
        """Update the device list. ``Harvester.update`` destroys every acquirer, so with
        cameras open each open interface updates its own list instead (GenTL's
        IFUpdateDeviceList leaves opened devices alone): a camera that was lost and came
        back can be found and reopened while the others stream."""
        if not self._open:
            self._harvester.update()
            return
        interfaces = getattr(self._harvester, "_ifaces", None)
        listing = getattr(self._harvester, "_device_info_list", None)
        if interfaces is None or listing is None:  # another harvesters version: keep the list
            log.warning("harvesters backend: cannot refresh the device list while cameras are open")
            return
        fresh = []
        for interface in interfaces:
            try:
                interface.module.update_device_info_list(self._harvester.timeout_for_update)
                fresh.extend(
                    HarvestersDeviceInfo(module=info, parent=interface)
                    for info in interface.module.device_info_list
                )
            except _GENICAM_ERRORS as exc:
                log.warning("harvesters backend: updating an interface's devices failed: %s", exc)
        listing[:] = fresh

    def discover(self) -> list[DeviceInfo]:
        self._refresh()
        found = []
        for device in self._harvester.device_info_list:
            props = device.property_dict  # absent properties come as None, not as exceptions
            found.append(DeviceInfo(
                backend=self.name,
                serial=str(props["serial_number"]),
                model=str(props.get("model") or ""),
                vendor=str(props.get("vendor") or ""),
                user_id=str(props.get("user_defined_name") or ""),
                address=str(props.get("id_") or ""),
            ))
        return found

    def open(self, serial_or_user_id: str) -> HarvestersCamera:
        found = self.discover()
        info = match_device(found, serial_or_user_id, self.name)
        if info is None:
            listing = ", ".join(f"{i.serial} ({i.model})" for i in found) or "none"
            raise CameraNotFound(
                f"harvesters backend: no camera with serial or user id {serial_or_user_id!r}; found: {listing}"
            )
        if info.serial in self._open:
            raise CameraError(f"harvesters backend: camera {info.serial} is already open")
        try:
            acquirer = self._harvester.create({"serial_number": info.serial})
        except (ValueError, *_GENICAM_ERRORS) as exc:
            raise CameraError(f"harvesters backend: could not open camera {info.serial}: {exc}") from exc
        camera = HarvestersCamera(acquirer, info, self._closed)
        self._open[info.serial] = camera
        return camera

    def _closed(self, serial: str) -> None:
        self._open.pop(serial, None)

    def close(self) -> None:
        """Close every camera still open, then release the producers."""
        for camera in list(self._open.values()):
            camera.close()
        self._harvester.reset()
