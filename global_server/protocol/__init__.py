"""The wire protocol every daemon speaks (docs/protocol.md), layer 1.

Messages (``messages``), their encoding (``codec``), the request/reply transport over
ZeroMQ with heartbeats (``control``) and its CURVE keys (``curve``). Imports nothing
from the rest of the appliance.
"""

from global_server.protocol import messages
from global_server.protocol.codec import (
    MAX_MESSAGE_BYTES,
    Envelope,
    ProtocolError,
    compatible,
    decode,
    decode_envelope,
    encode,
)
from global_server.protocol.messages import *  # noqa: F403 - the message types are the API

__all__ = [
    *messages.__all__,
    "MAX_MESSAGE_BYTES",
    "Envelope",
    "ProtocolError",
    "compatible",
    "decode",
    "decode_envelope",
    "encode",
]
