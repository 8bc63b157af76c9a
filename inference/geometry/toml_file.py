"""Read a TOML configuration file with every failure as one error that names the file.

Calibration files (here) and rig files (``acquisition.rigfile``) are read through this,
so both refuse the same inputs the same way:

- only a regular file is read, and at most :data:`MAX_TOML_BYTES` of it: a calibration
  path pointing at ``/dev/zero`` would otherwise be read until memory runs out, and a
  FIFO with no writer would hang the command (the file is opened non-blocking and
  checked with ``fstat`` before a byte is read);
- decode errors, nesting too deep for the parser (``RecursionError``) and integers too
  long for Python's int parser (more than 4300 digits) become ``error(...)`` naming the
  file, and for long integers the table and line where the number is.
"""

from __future__ import annotations

import os
import re
import stat
import sys
import tomllib
from typing import Any

# A 62-camera calibration is ~30 kB and a 62-camera rig file ~15 kB: 16 MiB is no limit
# for a real file and stops a runaway read long before it hurts.
MAX_TOML_BYTES = 16 * 1024 * 1024
_HEADER = re.compile(r"^[ \t]*\[+[ \t]*([^\]\n]+?)[ \t]*\]+", re.MULTILINE)


def _read_bounded(path: str | os.PathLike[str], what: str, error: type[Exception]) -> bytes:
    where = os.fspath(path)
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise error(f"{where}: no such {what}") from None
    except IsADirectoryError:
        raise error(f"{where}: is a folder, not a {what}") from None
    except OSError as exc:
        raise error(f"{where}: cannot read the {what}: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if stat.S_ISDIR(info.st_mode):
            raise error(f"{where}: is a folder, not a {what}")
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{where}: not a regular file (a {what} is read from a file, not a device or pipe)")
        if info.st_size > MAX_TOML_BYTES:
            raise error(
                f"{where}: {info.st_size} bytes is too large for a {what} "
                f"(at most {MAX_TOML_BYTES // (1024 * 1024)} MiB)"
            )
        chunks = []
        remaining = MAX_TOML_BYTES + 1  # the file may grow after fstat
        while remaining > 0:
            chunk = os.read(fd, min(remaining, 1 << 20))
            if not chunk:
                break
            chunks.append(chunk)
            remaining -= len(chunk)
        data = b"".join(chunks)
    except OSError as exc:
        raise error(f"{where}: cannot read the {what}: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > MAX_TOML_BYTES:
        raise error(f"{where}: too large for a {what} (at most {MAX_TOML_BYTES // (1024 * 1024)} MiB)")
    return data


def _long_integer_place(text: str) -> str:
    """'table 'x', line N' of the first integer too long to parse, or '' if none is found."""
    limit = sys.get_int_max_str_digits() or 4300
    match = re.search(rf"\d{{{limit + 1},}}", text)
    if match is None:
        return ""
    line = text.count("\n", 0, match.start()) + 1
    headers = [h.group(1) for h in _HEADER.finditer(text, 0, match.start())]
    table = f"table {headers[-1]!r}, " if headers else ""
    return f" ({table}line {line})"


def read_toml(
    path: str | os.PathLike[str], what: str, error: type[Exception] = ValueError
) -> dict[str, Any]:
    """The parsed document of ``path``; every problem raises ``error("<file>: ...")``.

    ``what`` names the kind of file in messages ("calibration file", "rig file").
    """
    where = os.fspath(path)
    data = _read_bounded(path, what, error)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise error(f"{where}: not a valid TOML file: {exc.reason} at byte {exc.start}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise error(f"{where}: not a valid TOML file: {exc}") from None
    except RecursionError:
        raise error(f"{where}: not a valid {what}: arrays or tables nested too deeply") from None
    except ValueError as exc:  # int() refusing a number of more than 4300 digits
        place = _long_integer_place(text)
        if place:
            raise error(f"{where}: a number too long to be a setting{place}") from None
        raise error(f"{where}: not a valid TOML file: {exc}") from None
