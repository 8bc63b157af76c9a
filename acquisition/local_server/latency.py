"""How long after its pulse a frame reaches the host: what the anchor subtracts.

Only the anchor (the first frame after arming or reconnecting) uses it, and it needs to
be right to within half a period (16.7 ms at 30 Hz): exposure, then the image's transfer
over the link (a GigE Vision camera streams at up to the link rate; readout overlaps
it), plus a fixed allowance for driver and host scheduling. The rig's
``[sync] receive_latency_ms`` overrides it where a rig has measured better.
"""

from __future__ import annotations

from acquisition.cameras.pixels import image_size_bytes
from acquisition.cameras.protocol import CameraSettings
from acquisition.rig_model import SyncSettings

GIGE_LINK_BITS_PER_S = 1e9
HOST_ALLOWANCE_NS = 1_000_000  # driver, interrupt and thread wake-up


def receive_latency_ns(
    settings: CameraSettings,
    sync: SyncSettings | None = None,
    *,
    link_bits_per_s: float = GIGE_LINK_BITS_PER_S,
) -> int:
    """Expected pulse-edge-to-host-receive delay of one camera's frames, in ns."""
    if sync is not None and sync.receive_latency_ms is not None:
        return round(sync.receive_latency_ms * 1e6)
    if not link_bits_per_s > 0:
        raise ValueError(f"link_bits_per_s must be > 0, got {link_bits_per_s!r}")
    transfer_ns = image_size_bytes(settings) * 8 / link_bits_per_s * 1e9
    return round(settings.exposure_us * 1e3 + transfer_ns) + HOST_ALLOWANCE_NS
