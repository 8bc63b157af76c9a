"""Pre-flight checks shared by the GenICam backends: timing, link capacity, health.

Each backend reads what its device exposes into a ``PreflightInputs`` (None where the
device has no such feature) and ``judge_preflight`` turns it into a report: problems
block a session, notes say what could not be checked.
"""

from __future__ import annotations

import pathlib
from dataclasses import dataclass, field

from acquisition.cameras.protocol import PreflightReport

MAX_DEVICE_TEMPERATURE_C = 70.0  # above this sensors drift and housings are out of spec
LINK_HEADROOM = 0.9  # use at most 90 % of the link: protocol overhead, resends
RMEM_MAX_PATH = pathlib.Path("/proc/sys/net/core/rmem_max")
RECOMMENDED_RMEM_BYTES = 67108864  # deploy/sysctl/60-oms-camera-network.conf
SOCKET_BUFFER_FRAMES = 2  # a frame in flight plus one while the receive thread is descheduled


@dataclass(frozen=True)
class PreflightInputs:
    camera_id: str
    trigger_rate_hz: float
    payload_bytes: int
    exposure_us: float | None = None
    readout_us: float | None = None
    max_frame_rate_hz: float | None = None  # the device's fastest free-run at these settings
    link_speed_bps: float | None = None
    temperature_c: float | None = None
    packet_resends: int | None = None
    needs_socket_buffer: bool = False  # GigE through a UDP socket
    problems: tuple[str, ...] = field(default=())
    notes: tuple[str, ...] = field(default=())


def socket_buffer_limit_bytes() -> int | None:
    """net.core.rmem_max, or None where the kernel does not say (not Linux)."""
    try:
        return int(RMEM_MAX_PATH.read_text().strip())
    except (OSError, ValueError):
        return None


def socket_buffer_problem(payload_bytes: int, limit: int | None) -> str | None:
    """The problem to report when a UDP stream cannot buffer SOCKET_BUFFER_FRAMES frames."""
    needed = SOCKET_BUFFER_FRAMES * payload_bytes
    if limit is None or limit >= needed:
        return None
    return (
        f"socket receive buffer limit net.core.rmem_max = {limit} bytes is below the {needed} "
        f"bytes the stream needs ({SOCKET_BUFFER_FRAMES} frames of {payload_bytes} bytes); fix: "
        f"sysctl -w net.core.rmem_max={RECOMMENDED_RMEM_BYTES} net.core.rmem_default="
        f"{RECOMMENDED_RMEM_BYTES} (deploy/sysctl/60-oms-camera-network.conf)"
    )


def judge_preflight(inputs: PreflightInputs) -> PreflightReport:
    if not inputs.trigger_rate_hz > 0:
        raise ValueError(f"trigger rate must be > 0 Hz, got {inputs.trigger_rate_hz!r}")
    problems = list(inputs.problems)
    notes = list(inputs.notes)
    period_us = 1e6 / inputs.trigger_rate_hz

    candidates = []
    if inputs.exposure_us is not None:
        candidates.append(inputs.exposure_us + (inputs.readout_us or 0.0))
        if inputs.readout_us is None:
            notes.append("readout time not offered by the camera; timing checked on exposure alone")
    if inputs.max_frame_rate_hz is not None and inputs.max_frame_rate_hz > 0:
        candidates.append(1e6 / inputs.max_frame_rate_hz)
    if candidates:
        min_period_us = max(candidates)
        if min_period_us > period_us:
            problems.append(
                f"exposure plus readout ({min_period_us:.0f} µs) does not fit the trigger period "
                f"({period_us:.0f} µs at {inputs.trigger_rate_hz:g} Hz)"
            )
    else:
        notes.append("neither exposure time nor frame-rate limit offered; timing not checked")

    stream_bps = inputs.payload_bytes * 8 * inputs.trigger_rate_hz
    if inputs.link_speed_bps is None:
        notes.append(f"link speed not offered; the stream needs {stream_bps / 1e6:.0f} Mbit/s")
    elif stream_bps > LINK_HEADROOM * inputs.link_speed_bps:
        problems.append(
            f"the stream ({stream_bps / 1e6:.0f} Mbit/s) exceeds {LINK_HEADROOM:.0%} of the "
            f"{inputs.link_speed_bps / 1e6:.0f} Mbit/s link"
        )

    if inputs.needs_socket_buffer:
        problem = socket_buffer_problem(inputs.payload_bytes, socket_buffer_limit_bytes())
        if problem is not None:
            problems.append(problem)

    if inputs.temperature_c is not None and inputs.temperature_c > MAX_DEVICE_TEMPERATURE_C:
        problems.append(
            f"device temperature {inputs.temperature_c:.1f} °C exceeds {MAX_DEVICE_TEMPERATURE_C:.0f} °C"
        )
    if inputs.packet_resends:
        notes.append(f"{inputs.packet_resends} packets were resent so far")

    return PreflightReport(
        camera_id=inputs.camera_id,
        problems=tuple(problems),
        notes=tuple(notes),
        temperature_c=inputs.temperature_c,
        link_speed_mbps=None if inputs.link_speed_bps is None else inputs.link_speed_bps / 1e6,
        packet_resends=inputs.packet_resends,
    )
