"""``FeatureAccess`` over an Aravis device's GenICam node map."""

from __future__ import annotations

import gi

try:
    gi.require_version("Aravis", "0.8")
except ValueError as exc:  # the typelib (gir1.2-aravis-0.8) is absent: an import failure
    raise ImportError(f"Aravis 0.8 GObject introspection data is not installed: {exc}") from exc
from gi.repository import Aravis, GLib

from acquisition.cameras.genicam_features import FeatureKind, FeatureValue

# concrete node classes first, then the interfaces that converters and registers implement
NODE_KINDS: tuple[tuple[type, FeatureKind], ...] = (
    (Aravis.GcEnumeration, FeatureKind.ENUMERATION),
    (Aravis.GcBoolean, FeatureKind.BOOLEAN),
    (Aravis.GcCommand, FeatureKind.COMMAND),
    (Aravis.GcInteger, FeatureKind.INTEGER),
    (Aravis.GcFloat, FeatureKind.FLOAT),
    (Aravis.GcString, FeatureKind.STRING),
)


class AravisFeatureAccess:
    def __init__(self, device: Aravis.Device) -> None:
        self.device = device
        self._kinds: dict[str, FeatureKind | None] = {}

    def kind(self, name: str) -> FeatureKind | None:
        if not self.device.is_feature_available(name):
            return None  # absent, or unavailable in the device's present state
        if name not in self._kinds:  # a node's type never changes
            node = self.device.get_feature(name)
            self._kinds[name] = next((k for cls, k in NODE_KINDS if isinstance(node, cls)), None)
        return self._kinds[name]

    def int_range(self, name: str) -> tuple[int, int, int]:
        low, high = self.device.get_integer_feature_bounds(name)
        return int(low), int(high), max(1, int(self.device.get_integer_feature_increment(name)))

    def float_range(self, name: str) -> tuple[float, float]:
        low, high = self.device.get_float_feature_bounds(name)
        return float(low), float(high)

    def enum_entries(self, name: str) -> tuple[str, ...]:
        return tuple(self.device.dup_available_enumeration_feature_values_as_strings(name))

    def read(self, name: str) -> FeatureValue:
        kind = self.kind(name)
        if kind is FeatureKind.INTEGER:
            return int(self.device.get_integer_feature_value(name))
        if kind is FeatureKind.FLOAT:
            return float(self.device.get_float_feature_value(name))
        if kind is FeatureKind.BOOLEAN:
            return bool(self.device.get_boolean_feature_value(name))
        if kind in (FeatureKind.ENUMERATION, FeatureKind.STRING):
            return str(self.device.get_string_feature_value(name))
        raise GLib.Error(f"feature {name} is not readable (kind {kind})")

    def write(self, name: str, value: FeatureValue) -> None:
        kind = self.kind(name)
        if kind is FeatureKind.INTEGER:
            self.device.set_integer_feature_value(name, int(value))
        elif kind is FeatureKind.FLOAT:
            self.device.set_float_feature_value(name, float(value))
        elif kind is FeatureKind.BOOLEAN:
            self.device.set_boolean_feature_value(name, bool(value))
        elif kind in (FeatureKind.ENUMERATION, FeatureKind.STRING):
            self.device.set_string_feature_value(name, str(value))
        else:
            raise GLib.Error(f"feature {name} is not writable (kind {kind})")
