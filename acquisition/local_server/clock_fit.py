"""A camera's device clock against the trigger index: ts ≈ offset + period·(k − k_ref).

The device timestamp of the exposure at trigger index k lies on a straight line in k
whose slope is the pulse period read on the camera's clock (the nominal period times
(1 + drift): the camera's crystal and the generator's both drift) and whose offset is
the camera's clock at the anchor. The fit is robust (a median of long-baseline slopes
over a bounded sample of filed frames, so one misplaced sample moves nothing) and
updated online every ``sample_every`` frames; an index is then
``k_ref + round((ts − ts_ref − offset) / slope)``, which holds across frame-id wraps,
transport losses and out-of-order delivery alike, since it never looks at the previous
frame. Memory is bounded (``samples`` points).
"""

from __future__ import annotations

from collections import deque

import numpy as np


class DeviceClockFit:
    def __init__(
        self,
        nominal_period_ns: float,
        *,
        sample_every: int = 16,
        samples: int = 128,
        max_drift_ppm: float = 1000.0,
    ) -> None:
        if not nominal_period_ns > 0:
            raise ValueError(f"clock fit nominal_period_ns must be > 0, got {nominal_period_ns!r}")
        if sample_every < 1:
            raise ValueError(f"clock fit sample_every must be >= 1, got {sample_every!r}")
        if samples < 4:
            raise ValueError(f"clock fit samples must be >= 4, got {samples!r}")
        self.nominal_period_ns = float(nominal_period_ns)
        self.max_drift_ppm = float(max_drift_ppm)
        self._sample_every = sample_every
        self._samples: deque[tuple[int, int]] = deque(maxlen=samples)
        self.slope_ns = float(nominal_period_ns)  # device ns per trigger index
        self.offset_ns = 0.0  # device ns at k_ref, relative to ts_ref
        self._k_ref: int | None = None
        self._ts_ref = 0
        self._since_sample = 0
        self._newest_k = -1

    @property
    def anchored(self) -> bool:
        return self._k_ref is not None

    @property
    def drift_ppm(self) -> float:
        return (self.slope_ns / self.nominal_period_ns - 1.0) * 1e6

    def anchor(self, index: int, ts_ns: int) -> None:
        """Start a new line through (index, ts): after a (re)connect the device clock may
        have restarted; the slope (the clock's rate) is kept."""
        self._k_ref, self._ts_ref = index, ts_ns
        self.offset_ns = 0.0
        self._samples.clear()
        self._samples.append((0, 0))
        self._since_sample = 0
        self._newest_k = index

    def shift_index(self, shift: int) -> None:
        """Renumber the line: every index on it moves by ``shift`` (the anchor was wrong)."""
        if self._k_ref is None:
            raise RuntimeError("clock fit used before anchor()")
        self._k_ref += shift
        self._newest_k += shift

    def locate(self, ts_ns: int) -> tuple[int, float]:
        """(nearest trigger index, residual in periods, within ±0.5) of a device timestamp."""
        if self._k_ref is None:
            raise RuntimeError("clock fit used before anchor()")
        position = (ts_ns - self._ts_ref - self.offset_ns) / self.slope_ns
        step = round(position)
        return self._k_ref + step, position - step

    def predict_ts(self, index: int) -> float:
        """The device timestamp the fit expects for trigger index ``index``."""
        if self._k_ref is None:
            raise RuntimeError("clock fit used before anchor()")
        return self._ts_ref + self.offset_ns + self.slope_ns * (index - self._k_ref)

    def add(self, index: int, ts_ns: int) -> None:
        """A filed frame; only the newest index is sampled (every ``sample_every``-th)."""
        if self._k_ref is None or index <= self._newest_k:
            return
        self._newest_k = index
        self._since_sample += 1
        if self._since_sample < self._sample_every:
            return
        self._since_sample = 0
        self._samples.append((index - self._k_ref, ts_ns - self._ts_ref))
        if len(self._samples) >= 2:
            self._refit()

    def _refit(self) -> None:
        points = np.array(self._samples, dtype=np.float64)
        x, y = points[:, 0], points[:, 1]
        half = max(1, len(x) // 2)
        dx = x[half:] - x[: len(x) - half]
        slope = float(np.median((y[half:] - y[: len(x) - half]) / dx))
        if abs(slope / self.nominal_period_ns - 1.0) * 1e6 > self.max_drift_ppm:
            return  # not a clock: keep the last good fit (the assigner sees off-grid frames)
        self.slope_ns = slope
        self.offset_ns = float(np.median(y - slope * x))
