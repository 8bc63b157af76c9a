"""Open a trigger generator by the device name a rig file or the command line gives.

Backends are imported lazily (``module:Class``), so a host without the serial drivers'
hardware can still use the simulated bus, and each class is checked against the
``TriggerGenerator`` protocol before it is constructed.
"""

from __future__ import annotations

import importlib
import math
from dataclasses import dataclass

from trigger.protocol import TriggerError, TriggerGenerator

PROTOCOL_METHODS = ("identify", "configure", "arm", "start", "stop", "status", "close")


@dataclass(frozen=True)
class GeneratorKind:
    target: str  # "module:Class"
    needs_port: bool  # a serial driver: takes port, baudrate and timeout_s
    description: str
    # constructor arguments that timeout_s also sets: every wait for the device is bounded by it
    timeout_arguments: tuple[str, ...] = ("timeout_s",)


GENERATORS: dict[str, GeneratorKind] = {
    "agilent33120a": GeneratorKind(
        "trigger.agilent33120a:Agilent33120A", True, "Agilent/HP 33120A over RS-232 (SCPI)"
    ),
    "triggerbox": GeneratorKind(
        "trigger.triggerbox:TriggerBox", True, "microcontroller trigger box (serial, counts pulses)",
        ("timeout_s", "boot_timeout_s"),  # the first IDENTIFY waits for the Arduino's reset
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


def open_generator(
    device: str,
    port: str | None = None,
    *,
    baudrate: int | None = None,
    timeout_s: float | None = None,
) -> TriggerGenerator:
    """Connect to ``device`` ("agilent33120a" | "triggerbox" | "sim") on ``port``.

    Serial devices need ``port`` (a device path or a pyserial URL such as
    ``socket://host:port``) and take ``baudrate`` and ``timeout_s`` (seconds, bounding
    every wait for the device; None: the driver's default); the simulated bus takes none
    of them.
    """
    cls = generator_class(device)
    kind = GENERATORS[device]
    if kind.needs_port and not port:
        raise ValueError(f"trigger device {device!r} needs a serial port (e.g. /dev/ttyUSB0)")
    if not kind.needs_port:
        for name, value in (("port", port), ("baudrate", baudrate), ("timeout_s", timeout_s)):
            if value is not None:
                raise ValueError(f"trigger device {device!r} takes no {name}, got {value!r}")
        generator = cls()
    else:
        options: dict[str, object] = {}
        if baudrate is not None:
            if isinstance(baudrate, bool) or not isinstance(baudrate, int) or baudrate <= 0:
                raise ValueError(f"trigger baudrate must be a positive whole number, got {baudrate!r}")
            options["baudrate"] = baudrate
        if timeout_s is not None:
            if isinstance(timeout_s, bool) or not isinstance(timeout_s, (int, float)) or not (
                math.isfinite(timeout_s) and timeout_s > 0
            ):
                raise ValueError(f"trigger timeout_s must be a finite number of seconds > 0, got {timeout_s!r}")
            options.update(dict.fromkeys(kind.timeout_arguments, float(timeout_s)))
        generator = cls(port, **options)
    if not isinstance(generator, TriggerGenerator):
        raise TypeError(f"{kind.target} returned {generator!r}, which is not a TriggerGenerator")
    return generator
