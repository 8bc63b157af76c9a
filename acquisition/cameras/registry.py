"""Camera backends by name, imported only when asked for.

A backend's stack (harvesters + genicam, PyGObject + libaravis) may be absent on a
host: importing it lazily keeps the rest working, and ``BackendUnavailable`` says
which piece is missing. Every backend class is checked against ``CameraBackend`` when
it is loaded, and every instance when it is created.
"""

from __future__ import annotations

import importlib
import inspect
import re
from typing import Any

from acquisition.cameras.protocol import CameraBackend, CameraError

BACKENDS: dict[str, str] = {
    "harvesters": "acquisition.cameras.harvesters_backend:HarvestersBackend",
    "aravis": "acquisition.cameras.aravis_backend:AravisBackend",
    "sim": "acquisition.cameras.sim:SimBackend",
}
TARGET_PATTERN = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")
REQUIRED_METHODS = ("discover", "open", "close")


class BackendUnavailable(CameraError):
    """The backend's software stack is not installed on this host."""


def backend_names() -> tuple[str, ...]:
    return tuple(BACKENDS)


def register_backend(name: str, target: str) -> None:
    """Add a backend as ``"package.module:ClassName"`` (imported on first use)."""
    if not name or not name.isidentifier():
        raise ValueError(f"camera backend name must be an identifier, got {name!r}")
    if not TARGET_PATTERN.match(target):
        raise ValueError(f"camera backend target must look like 'package.module:Class', got {target!r}")
    if name in BACKENDS and BACKENDS[name] != target:
        raise ValueError(f"camera backend {name!r} is already registered as {BACKENDS[name]!r}")
    BACKENDS[name] = target


def check_backend_class(name: str, cls: type) -> None:
    """Raise TypeError unless ``cls`` has the verbs and the ``name`` of a CameraBackend."""
    missing = [m for m in REQUIRED_METHODS if not callable(getattr(cls, m, None))]
    if missing:
        raise TypeError(
            f"camera backend {name!r} ({cls.__module__}.{cls.__qualname__}) lacks {', '.join(missing)}"
        )
    if getattr(cls, "name", None) != name:
        raise TypeError(
            f"camera backend {name!r} ({cls.__module__}.{cls.__qualname__}) must have "
            f"name = {name!r}, has {getattr(cls, 'name', None)!r}"
        )
    for method in REQUIRED_METHODS:
        parameters = [
            p for p in inspect.signature(getattr(cls, method)).parameters.values()
            if p.default is inspect.Parameter.empty and p.kind is p.POSITIONAL_OR_KEYWORD
        ]
        expected = 2 if method == "open" else 1  # self (+ serial_or_user_id)
        if len(parameters) != expected:
            raise TypeError(
                f"camera backend {name!r}: {method} must take {expected - 1} argument(s) "
                f"besides self, takes {len(parameters) - 1}"
            )


def load_backend_class(name: str) -> type:
    target = BACKENDS.get(name)
    if target is None:
        raise ValueError(f"camera backend must be one of {', '.join(BACKENDS)}, got {name!r}")
    module_name, class_name = target.split(":")
    try:
        module = importlib.import_module(module_name)
    except (ImportError, ValueError) as exc:  # gi.require_version raises ValueError
        raise BackendUnavailable(f"camera backend {name!r} is unavailable on this host: {exc}") from exc
    cls = getattr(module, class_name, None)
    if not isinstance(cls, type):
        raise TypeError(f"camera backend {name!r}: {module_name} has no class {class_name}")
    check_backend_class(name, cls)
    return cls


def create_backend(name: str, **options: Any) -> CameraBackend:
    """An instance of the named backend, built with its own options (cti paths, ...)."""
    backend = load_backend_class(name)(**options)
    if not isinstance(backend, CameraBackend):
        raise TypeError(f"camera backend {name!r} does not conform to CameraBackend")
    return backend


def unavailable_reason(name: str) -> str | None:
    """None where the backend can be loaded, else why it cannot."""
    try:
        load_backend_class(name)
    except BackendUnavailable as exc:
        return str(exc)
    return None
