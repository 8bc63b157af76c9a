"""Open a trigger generator by the device name a rig file or the command line gives.

Backends are imported lazily (``module:Class``), so a host without the serial drivers'
hardware can still use the simulated bus, and each class is checked against the
``TriggerGenerator`` protocol before it is constructed.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

from trigger.protocol import TriggerError, TriggerGenerator

PROTOCOL_METHODS = ("identify", "configure", "arm", "start", "stop", "status", "close")


@dataclass(frozen=True)
class GeneratorKind:
    target: str  # "module:Class"
    needs_port: bool
    description: str


GENERATORS: dict[str, GeneratorKind] = {
    "agilent33120a": GeneratorKind(
        "trigger.agilent33120a:Agilent33120A", True, "Agilent/HP 33120A over RS-232 (SCPI)"
    ),
    "triggerbox": GeneratorKind(
        "trigger.triggerbox:TriggerBox", True, "microcontroller trigger box (serial, counts pulses)"
    ),
    "sim": GeneratorKind(
        "trigger.sim_bus:SimulatedTriggerBus", False, "simulated trigger bus, in this process"
    ),
}


def known_devices() -> tuple[str, ...]:
    return tuple(sorted(GENERATORS))


def generator_class(device: str) -> type:
    """The class behind ``device``, imported and checked against the protocol."""
    kind = GENERATORS.get(device)
    if kind is None:
        raise ValueError(
            f"unknown trigger device {device!r}; expected one of {', '.join(known_devices())}"
        )
    module_name, _, class_name = kind.target.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), class_name)
    except (ImportError, AttributeError) as exc:
        raise TriggerError(
            f"trigger device {device!r} is not available: cannot load {kind.target} ({exc})"
        ) from exc
    missing = [name for name in PROTOCOL_METHODS if not callable(getattr(cls, name, None))]
    if missing:
        raise TypeError(f"{kind.target} is not a TriggerGenerator: it lacks {', '.join(missing)}")
    return cls


def open_generator(device: str, port: str | None = None, **options: object) -> TriggerGenerator:
    """Connect to ``device`` ("agilent33120a" | "triggerbox" | "sim") on ``port``.

    Serial devices need ``port``; the simulated bus takes none. ``options`` go to the
    backend's constructor (e.g. ``timeout_s``, ``baud``).
    """
    cls = generator_class(device)
    kind = GENERATORS[device]
    if kind.needs_port and not port:
        raise ValueError(f"trigger device {device!r} needs a serial port (e.g. /dev/ttyUSB0)")
    if not kind.needs_port and port:
        raise ValueError(f"trigger device {device!r} takes no port, got {port!r}")
    generator = cls(port, **options) if kind.needs_port else cls(**options)
    if not isinstance(generator, TriggerGenerator):
        raise TypeError(f"{kind.target} returned {generator!r}, which is not a TriggerGenerator")
    return generator
