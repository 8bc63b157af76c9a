"""Turn ``CameraSettings`` into GenICam feature writes, validated before any is written.

Both GenICam backends read and write the device through a ``FeatureAccess`` (a node
map seen through harvesters or Aravis). ``plan_configuration`` checks every setting
against what the device offers (presence, ranges, increments, enumeration entries) and
returns the writes in the order the device needs them, or raises one
``ConfigurationRefused`` listing every problem, per feature, naming the camera.
"""

from __future__ import annotations

import enum
import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol

from acquisition.cameras.protocol import (
    CameraSettings,
    ConfigurationRefused,
    TriggerMode,
)

log = logging.getLogger(__name__)

FeatureValue = int | float | str | bool

AUTO_FEATURES = ("ExposureAuto", "GainAuto", "BalanceWhiteAuto")
EXPOSURE_FEATURES = ("ExposureTime", "ExposureTimeAbs")  # SFNC name first, then the GigE 1.x one
FRAME_RATE_ENABLE_FEATURES = ("AcquisitionFrameRateEnable", "AcquisitionFrameRateEnabled")


class FeatureKind(enum.Enum):
    INTEGER = "integer"
    FLOAT = "float"
    ENUMERATION = "enumeration"
    BOOLEAN = "boolean"
    COMMAND = "command"
    STRING = "string"


class FeatureAccess(Protocol):
    """A device's features, as each GenICam backend exposes them."""

    def kind(self, name: str) -> FeatureKind | None:
        """The feature's kind; None where the device does not offer it (absent or unavailable)."""

    def int_range(self, name: str) -> tuple[int, int, int]:
        """(minimum, maximum, increment) of an integer feature."""

    def float_range(self, name: str) -> tuple[float, float]:
        """(minimum, maximum) of a float feature."""

    def enum_entries(self, name: str) -> tuple[str, ...]:
        """The enumeration entries available now."""

    def read(self, name: str) -> FeatureValue: ...

    def write(self, name: str, value: FeatureValue) -> None: ...


@dataclass(frozen=True)
class FeatureWrite:
    feature: str
    value: FeatureValue


@dataclass
class ConfigurationPlan:
    """The writes that apply a configuration, and what the device could not honour."""

    writes: list[FeatureWrite] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # settings the device lacks but that do not block


def first_present(access: FeatureAccess, names: tuple[str, ...]) -> str | None:
    return next((name for name in names if access.kind(name) is not None), None)


class _Planner:
    def __init__(self, camera_id: str, access: FeatureAccess, is_gige: bool) -> None:
        self.camera_id = camera_id
        self.access = access
        self.is_gige = is_gige
        self.problems: list[str] = []
        self.plan = ConfigurationPlan()

    def write(self, feature: str, value: FeatureValue) -> None:
        self.plan.writes.append(FeatureWrite(feature, value))

    def require(self, feature: str, kind: FeatureKind, why: str) -> bool:
        found = self.access.kind(feature)
        if found is None:
            self.problems.append(f"{feature} is not offered (needed for {why})")
            return False
        if found is not kind:
            self.problems.append(f"{feature} is a {found.value} feature, expected {kind.value}")
            return False
        return True

    def enum_value(self, feature: str, value: str, why: str) -> None:
        if not self.require(feature, FeatureKind.ENUMERATION, why):
            return
        entries = self.access.enum_entries(feature)
        if value not in entries:
            self.problems.append(f"{feature} {value!r} is not offered (offered: {', '.join(entries)})")
            return
        self.write(feature, value)

    def int_value(self, feature: str, value: int, maximum: int | None = None) -> bool:
        low, high, step = self.access.int_range(feature)
        if maximum is not None:
            high = maximum
        if not low <= value <= high:
            self.problems.append(f"{feature} {value} is out of range {low}..{high}")
            return False
        if step > 1 and (value - low) % step:
            self.problems.append(f"{feature} {value} is not {low} plus a multiple of {step}")
            return False
        return True

    def float_value(self, feature: str, value: float, unit: str) -> bool:
        low, high = self.access.float_range(feature)
        if not low <= value <= high:
            self.problems.append(f"{feature} {value:g} {unit} is out of range {low:g}..{high:g} {unit}")
            return False
        return True

    # -- groups, in the order they are written ------------------------------------------

    def auto_off(self) -> None:
        # automatic exposure, gain and white balance fight a calibrated, synchronised rig
        for feature in AUTO_FEATURES:
            if self.access.kind(feature) is FeatureKind.ENUMERATION:
                self.enum_value(feature, "Off", "switching automatic control off")

    def pixel_format(self, settings: CameraSettings) -> None:
        self.enum_value("PixelFormat", settings.pixel_format.value, "pixel_format")

    def region(self, settings: CameraSettings) -> None:
        ok = self.require("Width", FeatureKind.INTEGER, "width")
        ok = self.require("Height", FeatureKind.INTEGER, "height") and ok
        if not ok:
            return
        axes = (("Width", "OffsetX", ("WidthMax", "SensorWidth"), settings.width, settings.offset_x),
                ("Height", "OffsetY", ("HeightMax", "SensorHeight"), settings.height, settings.offset_y))
        checked: list[tuple[str, int, str, int, bool]] = []
        for size_name, offset_name, max_names, size, offset in axes:
            has_offset = self.access.kind(offset_name) is FeatureKind.INTEGER
            current_offset = int(self.access.read(offset_name)) if has_offset else 0
            max_name = first_present(self.access, max_names)
            if max_name is not None:
                size_max = int(self.access.read(max_name))
            else:  # the size maximum shrinks by the current offset; undo that
                size_max = self.access.int_range(size_name)[1] + current_offset
            if not self.int_value(size_name, size, size_max):
                continue
            if not has_offset:
                if offset:
                    self.problems.append(f"{offset_name} is not offered (needed for an offset of {offset})")
                else:
                    checked.append((size_name, size, offset_name, 0, False))
                continue
            if offset + size > size_max:
                self.problems.append(
                    f"{offset_name} {offset} + {size_name} {size} exceeds the sensor's {size_max}"
                )
                continue
            step = self.access.int_range(offset_name)[2]
            if step > 1 and offset % step:
                self.problems.append(f"{offset_name} {offset} is not a multiple of {step}")
                continue
            checked.append((size_name, size, offset_name, offset, current_offset != 0))
        # offsets to 0 first so that the new size always fits, then size, then offset
        for _size_name, _size, offset_name, _offset, offset_nonzero in checked:
            if offset_nonzero:
                self.write(offset_name, 0)
        for size_name, size, offset_name, offset, _ in checked:
            self.write(size_name, size)
            if offset:
                self.write(offset_name, offset)

    def exposure_and_gain(self, settings: CameraSettings) -> None:
        if self.access.kind("ExposureMode") is FeatureKind.ENUMERATION and "Timed" in self.access.enum_entries("ExposureMode"):
            self.write("ExposureMode", "Timed")
        exposure = first_present(self.access, EXPOSURE_FEATURES)
        if exposure is None:
            self.plan.notes.append(f"exposure: the camera offers no {' or '.join(EXPOSURE_FEATURES)}; exposure_us not applied")
        elif self.float_value(exposure, settings.exposure_us, "µs"):
            self.write(exposure, float(settings.exposure_us))
        if self.access.kind("Gain") is FeatureKind.FLOAT:
            if self.float_value("Gain", settings.gain_db, "dB"):
                self.write("Gain", float(settings.gain_db))
        else:
            self.plan.notes.append("gain: the camera offers no Gain feature in dB; gain_db not applied")

    def frame_rate_and_trigger(self, settings: CameraSettings) -> None:
        triggered = settings.trigger_mode is TriggerMode.ON
        enable = first_present(self.access, FRAME_RATE_ENABLE_FEATURES)
        if triggered:
            if enable is not None:
                self.write(enable, False)  # a frame-rate cap must not eat trigger pulses
        elif self.require("AcquisitionFrameRate", FeatureKind.FLOAT, "free-run frame_rate_hz"):
            if enable is not None:
                self.write(enable, True)
            if self.float_value("AcquisitionFrameRate", settings.frame_rate_hz, "Hz"):
                self.write("AcquisitionFrameRate", float(settings.frame_rate_hz))
        # the trigger after the frame rate: on some devices a rate write resets TriggerMode
        has_mode = self.access.kind("TriggerMode") is not None
        if not triggered and not has_mode:
            return  # a camera without triggers free-runs anyway
        if self.access.kind("TriggerSelector") is not None:
            self.enum_value("TriggerSelector", "FrameStart", "trigger_mode")
        if triggered:
            self.enum_value("TriggerSource", settings.trigger_source.value, "trigger_source")
            self.enum_value("TriggerActivation", settings.trigger_activation.value, "trigger_activation")
        self.enum_value("TriggerMode", settings.trigger_mode.value, "trigger_mode")

    def transport(self, settings: CameraSettings) -> None:
        for value, feature, key in (
            (settings.packet_size, "GevSCPSPacketSize", "packet_size"),
            (settings.inter_packet_delay, "GevSCPD", "inter_packet_delay"),
        ):
            if value is None:
                continue
            if not self.is_gige:
                self.problems.append(f"{key} applies to GigE Vision cameras only (got {value})")
            elif self.require(feature, FeatureKind.INTEGER, key) and self.int_value(feature, value):
                self.write(feature, value)


def plan_configuration(
    camera_id: str, settings: CameraSettings, access: FeatureAccess, is_gige: bool
) -> ConfigurationPlan:
    """Validate ``settings`` against the device and return the writes, in order.

    Raises ConfigurationRefused naming the camera and every offending feature; nothing
    has been written when it does.
    """
    planner = _Planner(camera_id, access, is_gige)
    planner.auto_off()
    planner.pixel_format(settings)
    planner.region(settings)
    planner.exposure_and_gain(settings)
    planner.frame_rate_and_trigger(settings)
    planner.transport(settings)
    if planner.problems:
        raise ConfigurationRefused(
            f"camera {camera_id} refused the configuration (nothing written): "
            + "; ".join(planner.problems)
        )
    return planner.plan


def apply_plan(camera_id: str, plan: ConfigurationPlan, access: FeatureAccess,
               backend_errors: tuple[type[BaseException], ...]) -> None:
    """Write the planned features in order; a refused write names the feature and the value."""
    for done, step in enumerate(plan.writes):
        try:
            access.write(step.feature, step.value)
        except backend_errors as exc:
            raise ConfigurationRefused(
                f"camera {camera_id} refused {step.feature} = {step.value!r} after {done} of "
                f"{len(plan.writes)} writes: {exc}"
            ) from exc
    for note in plan.notes:
        log.warning("camera %s: %s", camera_id, note)


def read_optional(access: FeatureAccess, names: tuple[str, ...],
                  convert: Callable[[FeatureValue], float] = float) -> float | None:
    """The first of ``names`` the device offers, converted; None where it offers none."""
    name = first_present(access, names)
    return None if name is None else convert(access.read(name))
