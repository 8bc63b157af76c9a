"""Minimal GVCP (GigE Vision control protocol) reads over UDP, independent of Aravis.

Reads are allowed from any host, even while another application holds control, so
they serve as a liveness probe of a streaming camera (a vanished device is found in one
round trip, where the library's heartbeat takes seconds) and to read the user-defined
name of a camera that is not open.
"""

from __future__ import annotations

import itertools
import socket
import struct

GVCP_PORT = 3956
GVCP_KEY = 0x42
FLAG_ACK_REQUIRED = 0x01
READREG_CMD, READREG_ACK = 0x0080, 0x0081
READMEM_CMD, READMEM_ACK = 0x0084, 0x0085
USER_NAME_ADDRESS, USER_NAME_LENGTH = 0xE8, 16  # bootstrap: user-defined name
CCP_ADDRESS = 0x0A00  # bootstrap: control channel privilege
CCP_ACCESS_BITS = 0x3  # exclusive or control access held by some application

_request_ids = itertools.count(1)


def _next_request_id() -> int:
    return next(_request_ids) % 0xFFFF + 1  # 1..65535; 0 is not a valid request id


def _exchange(address: str, command: int, payload: bytes, expected_ack: int,
              timeout_s: float) -> bytes | None:
    request_id = _next_request_id()
    header = struct.pack(">BBHHH", GVCP_KEY, FLAG_ACK_REQUIRED, command, len(payload), request_id)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        try:
            sock.sendto(header + payload, (address, GVCP_PORT))
            while True:
                reply = sock.recv(600)
                if len(reply) < 8:
                    return None
                status, answer, _length, ack_id = struct.unpack(">HHHH", reply[:8])
                if ack_id == request_id:  # a late answer to an earlier request is skipped
                    return reply[8:] if status == 0 and answer == expected_ack else None
        except (TimeoutError, ConnectionRefusedError):
            return None  # no answer, or nothing listens (ICMP port unreachable)


def read_register(address: str, register: int, timeout_s: float = 0.2) -> int | None:
    """A 32-bit bootstrap register, or None when the device does not answer."""
    reply = _exchange(address, READREG_CMD, struct.pack(">I", register), READREG_ACK, timeout_s)
    if reply is None or len(reply) < 4:
        return None
    return int(struct.unpack(">I", reply[:4])[0])


def device_answers(address: str, timeout_s: float = 0.2) -> bool:
    """True when a GigE Vision device answers at ``address`` (reads its version register)."""
    return read_register(address, 0x0, timeout_s) is not None


def someone_controls(address: str, timeout_s: float = 0.2) -> bool | None:
    """Whether an application holds control of the device; None when it does not answer.

    A controller that finds nobody in control has lost the device (it rebooted, or its
    heartbeat timed out), even though it answers again.
    """
    value = read_register(address, CCP_ADDRESS, timeout_s)
    return None if value is None else bool(value & CCP_ACCESS_BITS)


def read_user_name(address: str, timeout_s: float = 0.2) -> str | None:
    """The device's user-defined name ("" when unset), or None when it does not answer."""
    payload = struct.pack(">IHH", USER_NAME_ADDRESS, 0, USER_NAME_LENGTH)
    reply = _exchange(address, READMEM_CMD, payload, READMEM_ACK, timeout_s)
    if reply is None or len(reply) < 4 + USER_NAME_LENGTH:
        return None
    return reply[4:4 + USER_NAME_LENGTH].split(b"\0", 1)[0].decode("ascii", errors="replace")
