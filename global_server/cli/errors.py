"""What the command line reports as an operator error, and what as a bug.

An **operator error** (bad arguments, a bad or missing file, a setting a device refuses)
is one line on stderr and exit status 2. Everything else is an **internal error** (a
bug): exit status 1, a one-line summary, and the traceback with ``-v`` or
``OMS_DEBUG=1``. A ``ValueError`` from deep inside a layer is therefore a bug unless it is
one of the known operator types below, or the command raised it from what the operator
typed (``raise CommandError``, or a layer call wrapped in :func:`operator_input`).

The known operator types of the layers are the errors a layer raises *only* about its
input: a rig file (``ConfigError``), a calibration file (``CalibrationError``), an output
path (``OutputPathError``), a camera or trigger generator refusing a setting, a camera
that is not there. An ``OSError`` counts as the operator's when it is about a path the
operator named on the command line (or a file inside such a folder), or when the
system is out of space or read-only.
"""

from __future__ import annotations

import argparse
import contextlib
import errno
import os
import pathlib
from collections.abc import Iterator

from acquisition.cameras.protocol import CameraNotFound, ConfigurationRefused
from acquisition.cameras.registry import BackendUnavailable
from acquisition.config_schema import ConfigError
from acquisition.storage.export import ExportError
from acquisition.storage.format import StorageFormatError, UnknownCamera
from acquisition.storage.ring_files import VolumeFull
from acquisition.storage.writer import RecordingFull
from inference.geometry.atomic_write import OutputPathError
from inference.geometry.calibration_file import CalibrationError
from trigger.protocol import TriggerConfigurationError, WrongInstrument

EXIT_INTERNAL_ERROR = 1
EXIT_OPERATOR_ERROR = 2


class CommandError(Exception):
    """An operator error: bad arguments, a missing file, a capability not yet available."""


class NotYetAvailable(CommandError):
    """A capability the appliance maps out but has not built yet."""

    def __init__(self, what: str, issue: str) -> None:
        super().__init__(f"{what} is not yet available (it lands with the {issue} issue)")


# Raised by the layers only about their input: always the operator's to fix.
LAYER_OPERATOR_ERRORS: tuple[type[BaseException], ...] = (
    ConfigError,
    CalibrationError,
    OutputPathError,
    ConfigurationRefused,
    CameraNotFound,
    BackendUnavailable,
    TriggerConfigurationError,
    WrongInstrument,
    StorageFormatError,  # a ring, index or manifest that is not what the format says
    UnknownCamera,
    ExportError,
    VolumeFull,
    RecordingFull,
)
# The machine, not the program: a full disk or a read-only mount.
ENVIRONMENT_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS})


@contextlib.contextmanager
def operator_input(prefix: str = "") -> Iterator[None]:
    """Treat a ``ValueError`` of the wrapped call as the operator's: it checked their input.

    Wrap only a call whose arguments come from the command line (building a settings
    object from options, a layer's argument check); ``prefix`` is put before the message.
    """
    try:
        yield
    except ValueError as exc:
        raise CommandError(f"{prefix}{exc}") from exc


def _paths_named(args: argparse.Namespace) -> list[pathlib.Path]:
    """Every path-like value the operator gave (paths, and strings such as serial ports)."""
    found: list[pathlib.Path] = []
    for value in vars(args).values():
        for item in value if isinstance(value, list | tuple) else (value,):
            if isinstance(item, pathlib.Path | str) and str(item):
                found.append(pathlib.Path(item))
    return found


def _is_under(path: pathlib.Path, folder: pathlib.Path) -> bool:
    return path == folder or folder in path.parents


def is_operator_error(exc: BaseException, args: argparse.Namespace) -> bool:
    """Whether ``exc`` is the operator's to fix (exit 2) rather than a bug (exit 1)."""
    if isinstance(exc, (CommandError, *LAYER_OPERATOR_ERRORS)):
        return True
    if isinstance(exc, OSError):
        if exc.errno in ENVIRONMENT_ERRNOS:
            return True
        for name in (exc.filename, exc.filename2):
            if name is None:
                continue
            path = pathlib.Path(os.fsdecode(name))
            if any(_is_under(path, given) for given in _paths_named(args)):
                return True
    return False


def one_line(text: str) -> str:
    """A message fit for one line of stderr."""
    return " / ".join(part.strip() for part in str(text).strip().splitlines() if part.strip())
