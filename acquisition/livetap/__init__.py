"""The live tap: each camera's newest raw frames in shared memory, for live-pose workers."""

from acquisition.livetap.layout import tap_name
from acquisition.livetap.reader import LiveTapReader, TapFrame, TapState
from acquisition.livetap.writer import LiveTapWriter

__all__ = ["LiveTapReader", "LiveTapWriter", "TapFrame", "TapState", "host_tap_prefix", "tap_name"]


def host_tap_prefix(host: str) -> str:
    """The tap name prefix of a host's local server: what its pose worker reads by default."""
    return f"oms-{host}"
