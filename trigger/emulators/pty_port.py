"""A real pseudo-terminal for serial emulators, and a thread that serves it.

The emulator holds the master side; ``PtyPort.port`` is the slave path to give pyserial,
so drivers are tested through real serial I/O (termios, timeouts, hang-ups) rather than
a mock. ``PtyServer`` feeds received bytes to a handler on a background thread and can
inject the faults a serial link has in the field: a dropped connection (the master is
closed, so the client's next read or write fails) and an instrument gone silent.
"""

from __future__ import annotations

import errno
import logging
import os
import select
import termios
import threading
import tty
from collections.abc import Callable
from dataclasses import dataclass
from types import TracebackType
from typing import Protocol

log = logging.getLogger(__name__)

_BAUD_BY_CONSTANT = {
    getattr(termios, f"B{rate}"): rate
    for rate in (300, 600, 1200, 2400, 4800, 9600, 19200, 38400, 57600, 115200, 230400)
}
_BYTESIZE_BY_FLAG = {termios.CS5: 5, termios.CS6: 6, termios.CS7: 7, termios.CS8: 8}


@dataclass(frozen=True)
class LineSettings:
    """What the client configured on its end of the line (read back from termios).

    Linux keeps a pty's baud rate and stop bits as set, but forces 8 data bits and no
    parity, so a client's bytesize and parity cannot be checked through a pty.
    """

    baud: int | None  # None: a rate outside the table above
    bytesize: int
    parity: str  # "N", "E" or "O", as pyserial spells it
    stopbits: int


class PtyPort:
    """One pseudo-terminal pair in raw mode; this side reads and writes the master.

    The slave stays open here as well, so that the master does not report EIO while no
    client is attached, and so that the client's termios settings can be read back.
    """

    def __init__(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing, no CR/LF mapping
        os.set_blocking(self._master, False)
        self.port: str = os.ttyname(self._slave)
        self._write_lock = threading.Lock()
        self._closed = False

    @property
    def closed(self) -> bool:
        return self._closed

    def fileno(self) -> int:
        """The master fd (for ``select``)."""
        if self._closed:
            raise OSError(errno.EBADF, f"pseudo-terminal {self.port} is closed")
        return self._master

    def read(self, max_bytes: int = 4096, timeout_s: float | None = 0.0) -> bytes:
        """Up to ``max_bytes`` the client wrote; ``b""`` when nothing came within ``timeout_s``."""
        ready, _, _ = select.select([self.fileno()], [], [], timeout_s)
        if not ready:
            return b""
        try:
            return os.read(self._master, max_bytes)
        except BlockingIOError:
            return b""
        except OSError as exc:
            if exc.errno == errno.EIO:  # no client has the slave open: nothing to read
                return b""
            raise

    def write(self, data: bytes, timeout_s: float = 1.0) -> None:
        """Write all of ``data`` to the client; TimeoutError if it stops draining the line."""
        with self._write_lock:
            view = memoryview(data)
            while view:
                _, ready, _ = select.select([], [self.fileno()], [], timeout_s)
                if not ready:
                    raise TimeoutError(
                        f"pseudo-terminal {self.port}: client did not read {len(view)} bytes "
                        f"within {timeout_s} s"
                    )
                try:
                    view = view[os.write(self._master, view) :]
                except BlockingIOError:
                    continue

    def line_settings(self) -> LineSettings:
        """The baud rate, data bits, parity and stop bits the client set on the slave."""
        cflag, ospeed = (termios.tcgetattr(self._slave)[i] for i in (2, 5))
        if cflag & termios.PARENB:
            parity = "O" if cflag & termios.PARODD else "E"
        else:
            parity = "N"
        return LineSettings(
            baud=_BAUD_BY_CONSTANT.get(ospeed),
            bytesize=_BYTESIZE_BY_FLAG[cflag & termios.CSIZE],
            parity=parity,
            stopbits=2 if cflag & termios.CSTOPB else 1,
        )

    def close(self) -> None:
        """Close both sides; a client still attached sees the line hang up. Idempotent."""
        if self._closed:
            return
        self._closed = True
        with self._write_lock:
            os.close(self._master)
            os.close(self._slave)

    def __enter__(self) -> PtyPort:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class ByteHandler(Protocol):
    """What a ``PtyServer`` serves: bytes from the client in, reply bytes out."""

    def feed(self, data: bytes) -> bytes:
        """Consume bytes the client wrote; return what to write back (may be empty)."""


class LineAssembler:
    """Splits a byte stream into lines on ``terminator`` and answers each one.

    ``answer(line)`` returns the reply text (its terminator added here) or None for a
    command that has no reply. CR before the terminator is dropped (terminals send CRLF).
    """

    def __init__(
        self,
        answer: Callable[[str], str | None],
        terminator: bytes = b"\n",
        reply_terminator: bytes = b"\r\n",
        encoding: str = "ascii",
    ) -> None:
        self._answer = answer
        self._terminator = terminator
        self._reply_terminator = reply_terminator
        self._encoding = encoding
        self._pending = bytearray()

    def feed(self, data: bytes) -> bytes:
        self._pending += data
        replies = bytearray()
        while (end := self._pending.find(self._terminator)) >= 0:
            raw = bytes(self._pending[:end]).rstrip(b"\r")
            del self._pending[: end + len(self._terminator)]
            reply = self._answer(raw.decode(self._encoding, errors="replace"))
            if reply is not None:
                replies += reply.encode(self._encoding) + self._reply_terminator
        return bytes(replies)


class PtyServer:
    """Serves a ``ByteHandler`` on a real pseudo-terminal from a background thread.

    Faults: ``go_silent()`` stops every reply (by default the handler still hears and
    acts, as with a broken transmit line; ``still_executes=False`` discards the input
    too, as a hung instrument does); ``drop_connection()`` closes the master, so the
    client's next I/O fails as with a pulled cable. ``send()`` writes unsolicited bytes
    (e.g. a box reporting a count).
    """

    def __init__(self, handler: ByteHandler, name: str = "pty-emulator") -> None:
        self._handler = handler
        self._pty = PtyPort()
        self.port: str = self._pty.port
        self._silent = threading.Event()
        self._deaf = threading.Event()
        self._stop = threading.Event()
        self._wake_r, self._wake_w = os.pipe()
        self._closed = False
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._serve, name=f"{name} {self.port}", daemon=True)
        self._thread.start()

    @property
    def connected(self) -> bool:
        """False once the connection was dropped or the server closed."""
        return not self._pty.closed

    @property
    def error(self) -> BaseException | None:
        """The exception that ended the serving thread, if one did."""
        return self._error

    def line_settings(self) -> LineSettings:
        return self._pty.line_settings()

    def go_silent(self, silent: bool = True, *, still_executes: bool = True) -> None:
        """Stop (or resume) replying; with ``still_executes=False`` input is discarded unheard."""
        if silent:
            if not still_executes:
                self._deaf.set()
            self._silent.set()
        else:
            self._silent.clear()
            self._deaf.clear()

    @property
    def silent(self) -> bool:
        return self._silent.is_set()

    def send(self, data: bytes, timeout_s: float = 1.0) -> None:
        """Write unsolicited bytes to the client (dropped while silent or disconnected)."""
        if self._silent.is_set() or self._pty.closed:
            return
        self._pty.write(data, timeout_s)

    def drop_connection(self) -> None:
        """Hang up: close the master so the client's next read or write fails."""
        self._shut_down()

    def close(self) -> None:
        """Stop serving and release every fd. Idempotent."""
        if self._closed:
            return
        self._shut_down()
        self._closed = True
        os.close(self._wake_r)
        os.close(self._wake_w)

    def _shut_down(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        os.write(self._wake_w, b"x")
        self._thread.join()
        self._pty.close()

    def _serve(self) -> None:
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self._pty.fileno(), self._wake_r], [], [])
                if self._stop.is_set():
                    return
                if self._pty.fileno() not in ready:
                    continue
                data = self._pty.read()
                if not data or self._deaf.is_set():
                    continue
                reply = self._handler.feed(data)
                if reply and not self._silent.is_set():
                    self._pty.write(reply)
        except Exception as exc:  # kept for the owner to inspect; the log says why it ended
            self._error = exc
            log.exception("emulator on %s stopped serving", self.port)

    def __enter__(self) -> PtyServer:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
