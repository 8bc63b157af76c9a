"""The hardware-in-loop sync check: after a burst of exactly N pulses, did every camera
deliver exactly N frames, on time, with intervals and a clock within tolerance?

:class:`SyncCheck` collects the sync records a session's hosts send (subscribe it to the
controller: ``controller.subscribe_records(check.add)``) and :meth:`SyncCheck.verdicts`
judges each camera:

- every trigger index 0..N-1 delivered once (a missing one names the first index);
- no frame received by its host later than ``frame_wait_ms`` after its pulse's edge
  (host receive time less the clock-corrected exposure: ``late``, naming the index);
- device-timestamp intervals within ``interval_tolerance_us`` of the pulse period
  (naming the first index off), and the device clock's drift against the pulses (a
  least-squares slope over the burst) within ``drift_tolerance_ppm``.

Pure: no sockets, no clocks. When the records reach the global server does not count: a
local server may batch them (the daemon sends them once a second).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from global_server.protocol import messages as m


@dataclass(frozen=True)
class CheckSettings:
    pulses: int
    rate_hz: float
    frame_wait_ms: float = 500.0
    interval_tolerance_us: float = 500.0
    drift_tolerance_ppm: float = 100.0

    def __post_init__(self) -> None:
        if not isinstance(self.pulses, int) or self.pulses < 2:
            raise ValueError(f"--pulses must be an integer >= 2, got {self.pulses!r}")
        for key in ("rate_hz", "frame_wait_ms", "interval_tolerance_us", "drift_tolerance_ppm"):
            value = getattr(self, key)
            if not value > 0:
                raise ValueError(f"sync check {key} must be > 0, got {value!r}")


@dataclass(frozen=True)
class CameraVerdict:
    camera: str
    expected: int
    received: int
    duplicates: int
    missing: tuple[int, ...]  # trigger indices without a frame
    late: tuple[int, ...]  # trigger indices whose frame reached its host after frame_wait_ms
    worst_interval_error_us: float | None
    worst_interval_index: int | None  # the later index of the worst interval
    drift_ppm: float | None
    failures: tuple[str, ...]  # one line each, naming the camera and the trigger index

    @property
    def passed(self) -> bool:
        return not self.failures


class SyncCheck:
    def __init__(self, cameras: Sequence[str], settings: CheckSettings) -> None:
        self.cameras = tuple(cameras)
        self.settings = settings
        n = settings.pulses
        self._column = {c: i for i, c in enumerate(self.cameras)}
        self._count = np.zeros((len(self.cameras), n), np.int32)
        self._device = np.full((len(self.cameras), n), np.nan)
        self._lag_ns = np.zeros((len(self.cameras), n), np.float64)
        self.outside = 0  # records past index N-1 or of unknown cameras

    def add(self, batch: m.SyncRecords) -> None:
        """Every record of a batch."""
        n = self.settings.pulses
        for r in batch.records:
            c = self._column.get(r.camera)
            if c is None or not 0 <= r.trigger_index < n:
                self.outside += 1
                continue
            k = r.trigger_index
            self._count[c, k] += 1
            if r.corrected_time_ns is not None:  # without one, lateness cannot be told
                self._lag_ns[c, k] = max(self._lag_ns[c, k], r.host_time_ns - r.corrected_time_ns)
            if r.device_time_ns is not None:
                self._device[c, k] = r.device_time_ns

    def verdicts(self) -> tuple[CameraVerdict, ...]:
        s = self.settings
        period_ns = 1e9 / s.rate_hz
        out = []
        for c, name in enumerate(self.cameras):
            count = self._count[c]
            delivered = count > 0
            missing = tuple(int(k) for k in np.flatnonzero(~delivered))
            late = tuple(
                int(k)
                for k in np.flatnonzero(delivered & (self._lag_ns[c] > s.frame_wait_ms * 1e6))
            )
            failures = []
            if missing:
                failures.append(
                    f"{name}: no frame for trigger index {missing[0]}"
                    + (
                        f" (and {len(missing) - 1} more: {_ranges(missing)})"
                        if len(missing) > 1
                        else ""
                    )
                )
            if late:
                failures.append(
                    f"{name}: frame of trigger index {late[0]} reached its host {self._lag_ns[c, late[0]] / 1e6:.0f} ms after its pulse "
                    f"(limit {s.frame_wait_ms:g} ms)"
                    + (f", and {len(late) - 1} more" if len(late) > 1 else "")
                )
            duplicates = int(np.sum(np.maximum(count - 1, 0)))
            if duplicates:
                k = int(np.flatnonzero(count > 1)[0])
                failures.append(
                    f"{name}: {duplicates} duplicate frame(s), the first at trigger index {k}"
                )
            worst_us = worst_k = drift = None
            k = np.flatnonzero(~np.isnan(self._device[c]))
            if len(k) >= 2:
                t = self._device[c, k]
                per_pulse = np.diff(t) / np.diff(k)
                error_us = np.abs(per_pulse - period_ns) / 1e3
                i = int(np.argmax(error_us))
                worst_us, worst_k = float(error_us[i]), int(k[i + 1])
                slope = np.polyfit(k.astype(np.float64), t - t[0], 1)[0]
                drift = float((slope / period_ns - 1) * 1e6)
                if worst_us > s.interval_tolerance_us:
                    failures.append(
                        f"{name}: interval before trigger index {worst_k} is {per_pulse[i] / 1e6:.3f} ms, "
                        f"{worst_us:.0f} us off the {period_ns / 1e6:.3f} ms period (limit {s.interval_tolerance_us:g} us)"
                    )
                if abs(drift) > s.drift_tolerance_ppm:
                    failures.append(
                        f"{name}: clock drifts {drift:+.1f} ppm against the pulses over trigger indices "
                        f"{int(k[0])}-{int(k[-1])} (limit {s.drift_tolerance_ppm:g} ppm)"
                    )
            out.append(
                CameraVerdict(
                    name,
                    s.pulses,
                    int(delivered.sum()),
                    duplicates,
                    missing,
                    late,
                    worst_us,
                    worst_k,
                    drift,
                    tuple(failures),
                )
            )
        return tuple(out)


def _ranges(indices: Sequence[int], most: int = 6) -> str:
    runs: list[list[int]] = []
    for k in indices:
        if runs and k == runs[-1][1] + 1:
            runs[-1][1] = k
        else:
            runs.append([k, k])
    text = ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs[:most])
    return text + (", ..." if len(runs) > most else "")


def table(verdicts: Sequence[CameraVerdict], hosts: dict[str, str] | None = None) -> str:
    """The per-camera table ``oms sync-check`` prints."""
    hosts = hosts or {}
    head = f"{'camera':<10} {'host':<8} {'expected':>8} {'received':>8} {'missing':>7} {'late':>4} {'dup':>3} {'worst dt us':>11} {'drift ppm':>9}  verdict"
    rows = [head, "-" * len(head)]
    for v in verdicts:
        worst = "-" if v.worst_interval_error_us is None else f"{v.worst_interval_error_us:.1f}"
        drift = "-" if v.drift_ppm is None else f"{v.drift_ppm:+.1f}"
        rows.append(
            f"{v.camera:<10} {hosts.get(v.camera, ''):<8} {v.expected:>8} {v.received:>8} {len(v.missing):>7} "
            f"{len(v.late):>4} {v.duplicates:>3} {worst:>11} {drift:>9}  {'pass' if v.passed else 'FAIL'}"
        )
    return "\n".join(rows)
