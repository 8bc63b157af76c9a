"""Write an output file whole: a reader sees the old file or the new one, never half of one.

One helper for every output the appliance writes (calibration files, triangulated poses,
the simulated studio's frames and ground truth). It lives in layer 1 because calibration
saving is geometry; every layer above may use it.

What it guarantees, and why:

- The data goes to a temporary file in the target's folder, created with a random name
  and ``O_EXCL`` (``tempfile.mkstemp``), so a symbolic link planted under a predictable
  name (``{path}.tmp-{pid}``) is never followed; the temporary file is renamed over the
  target only once it is complete.
- The target is replaced only if it is absent or a regular file: ``-o /dev/null`` run as
  root must not turn the device node into a regular file, nor may a FIFO, socket, folder
  or symbolic link be swapped for one.
- The result has the usual mode: an existing file keeps its permission bits; a new one
  gets ``0o666`` less the umask, as ``open()`` would give it (``mkstemp`` alone leaves 0600).
- Every failure is an :class:`OutputPathError` naming the target, never the temporary
  file, and the temporary file is removed.
"""

from __future__ import annotations

import contextlib
import os
import pathlib
import stat
import tempfile
from collections.abc import Iterator
from typing import IO, Literal, overload

_NEW_FILE_MODE = 0o666


class OutputPathError(OSError):
    """An output cannot be written where asked; the message names the path and the reason."""


def _umask() -> int:
    """The process umask, read without changing it where the system allows (Linux)."""
    try:
        with open("/proc/self/status", encoding="ascii") as status:
            for line in status:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    # Elsewhere the only way is to set it and put it back (a brief race with other threads).
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISLNK, "a symbolic link"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def _target_mode(path: pathlib.Path) -> int:
    """The permission bits the written file gets; refuse a target that is not a regular file."""
    try:
        info = os.lstat(path)
    except FileNotFoundError:
        return _NEW_FILE_MODE & ~_umask()
    except OSError as exc:
        raise OutputPathError(f"cannot write {str(path)!r}: {exc.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise OutputPathError(
            f"cannot write {str(path)!r}: it exists and is {_kind(info.st_mode)}; "
            "an output replaces only a regular file"
        )
    return stat.S_IMODE(info.st_mode)


def _check_folder(folder: pathlib.Path, path: pathlib.Path) -> None:
    if not folder.exists():
        raise OutputPathError(f"cannot write {str(path)!r}: folder {str(folder)!r} does not exist")
    if not folder.is_dir():
        raise OutputPathError(f"cannot write {str(path)!r}: {str(folder)!r} is not a folder")


@overload
def atomic_write(
    path: str | os.PathLike[str], *, binary: Literal[True] = ..., durable: bool = ...
) -> contextlib.AbstractContextManager[IO[bytes]]: ...
@overload
def atomic_write(
    path: str | os.PathLike[str], *, binary: Literal[False], durable: bool = ...
) -> contextlib.AbstractContextManager[IO[str]]: ...


@contextlib.contextmanager
def atomic_write(
    path: str | os.PathLike[str], *, binary: bool = True, durable: bool = True
) -> Iterator[IO]:
    """A file object whose contents replace ``path`` when the ``with`` block ends cleanly.

    ``binary=False`` gives a UTF-8 text file with ``\\n`` line ends. ``durable`` fsyncs the
    file and its folder before and after the rename (a calibration survives a power cut);
    bulk outputs that can be regenerated (rendered frames) may skip it. If the block
    raises, ``path`` is untouched and the temporary file removed.
    """
    target = pathlib.Path(path)
    folder = target.parent
    _check_folder(folder, target)
    mode = _target_mode(target)
    try:
        fd, temporary = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=folder)
    except OSError as exc:
        raise OutputPathError(f"cannot write {str(target)!r}: {exc.strerror}") from None
    try:
        try:
            os.fchmod(fd, mode)
            handle = (
                os.fdopen(fd, "wb")
                if binary
                else os.fdopen(fd, "w", encoding="utf-8", newline="\n")
            )
        except BaseException:
            os.close(fd)
            raise
        with handle:
            yield handle
            handle.flush()
            if durable:
                os.fsync(handle.fileno())
        # Checked again just before the rename: the target may have changed meanwhile.
        _target_mode(target)
        os.replace(temporary, target)
        temporary = None
        if durable:
            _fsync_folder(folder)
    except OutputPathError:
        raise
    except OSError as exc:
        if exc.filename is not None and os.fspath(exc.filename) != temporary:
            raise  # about some other file the caller's block touched
        raise OutputPathError(f"cannot write {str(target)!r}: {exc.strerror or exc}") from None
    finally:
        if temporary is not None:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(temporary)


def _fsync_folder(folder: pathlib.Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return  # some file systems do not open folders; the rename itself has happened
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def write_bytes_atomic(path: str | os.PathLike[str], data: bytes, *, durable: bool = True) -> None:
    """Replace ``path`` with ``data`` (see :func:`atomic_write`)."""
    with atomic_write(path, durable=durable) as handle:
        handle.write(data)


def write_text_atomic(path: str | os.PathLike[str], text: str, *, durable: bool = True) -> None:
    """Replace ``path`` with ``text`` encoded as UTF-8 (see :func:`atomic_write`)."""
    with atomic_write(path, binary=False, durable=durable) as handle:
        handle.write(text)
