"""The detections endpoint, derived from the rig's pose-stream endpoint unless given.

The pose server binds both sockets; by default the detections socket is the pose
stream's with the port + 1 (``tcp://H:5552`` -> ``tcp://H:5553``) or, for ``ipc://P``,
``ipc://P.detections``. Workers connect to it, so a pose stream bound on ``*`` gives them
no address to connect to: they need ``--detections`` then.
"""

from __future__ import annotations

import re

_TCP = re.compile(r"^tcp://(?P<host>\[[^\]]+\]|[^:/\[\]]+):(?P<port>\d+)$")


def detections_endpoint(pose_stream: str, *, for_connect: bool) -> str:
    if pose_stream.startswith("ipc://"):
        return pose_stream + ".detections"
    match = _TCP.match(pose_stream)
    if match is None:
        raise ValueError(
            f"pose stream endpoint {pose_stream!r}: expected tcp://HOST:PORT or ipc://PATH"
        )
    host, port = match["host"], int(match["port"])
    if port == 0 or port >= 65535:
        raise ValueError(
            f"pose stream endpoint {pose_stream!r}: port {port} leaves no next port for detections; give --detections"
        )
    if for_connect and host == "*":
        raise ValueError(
            f"pose stream endpoint {pose_stream!r} is bound on '*': give --detections tcp://POSE_SERVER_HOST:PORT"
        )
    return f"tcp://{host}:{port + 1}"


def connect_address(endpoint: str) -> str:
    """A bind address made connectable: ``tcp://*:P`` -> ``tcp://127.0.0.1:P`` (same machine)."""
    return endpoint.replace("tcp://*:", "tcp://127.0.0.1:", 1)
