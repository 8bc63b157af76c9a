"""The host's pulse timeline, made once per session and shared by its cameras' assigners.

Where the host hears the pulses themselves (the simulated TTL wire, an in-process sim
bus) the first pulse makes the timeline and every later one is noted exactly. Where it
does not (real cameras on a coax cable), the timeline starts at the first frame any
camera of the host delivers, less that camera's receive latency: cameras are armed
before the generator starts, so that frame belongs to pulse 0 (DESIGN.md: indices
count from the session's arm).
"""

from __future__ import annotations

import threading

from acquisition.local_server.pulse_timeline import PulseTimeline
from trigger.observe import EventSource, Pulse, Subscription


class HostTimeline:
    def __init__(self, period_ns: float, pulses: EventSource[Pulse] | None = None) -> None:
        if not period_ns > 0:
            raise ValueError(f"host timeline period_ns must be > 0, got {period_ns!r}")
        self.period_ns = float(period_ns)
        self._lock = threading.Lock()
        self._timeline: PulseTimeline | None = None
        self._ready = threading.Event()
        self.pulses_heard = 0
        self.newest_pulse: int | None = None
        self._subscription: Subscription | None = pulses.subscribe(self._on_pulse) if pulses is not None else None
        self.hears_pulses = pulses is not None

    def _on_pulse(self, pulse: Pulse) -> None:
        with self._lock:
            if self._timeline is None:
                self._timeline = PulseTimeline(pulse.edge_time_ns - round(pulse.index * self.period_ns), self.period_ns)
            self._timeline.note_pulse(pulse.index, pulse.edge_time_ns)
            self.pulses_heard += 1
            self.newest_pulse = pulse.index if self.newest_pulse is None else max(self.newest_pulse, pulse.index)
        self._ready.set()

    def for_frame(self, host_receive_ns: int, receive_latency_ns: int, wait_s: float = 0.5) -> PulseTimeline | None:
        """The timeline, made from this frame where nothing made it yet and no pulses are
        heard; None when pulses are heard but none has arrived within ``wait_s``."""
        if self._timeline is not None:
            return self._timeline
        if self.hears_pulses:
            self._ready.wait(wait_s)
            return self._timeline
        with self._lock:
            if self._timeline is None:
                self._timeline = PulseTimeline(host_receive_ns - receive_latency_ns, self.period_ns)
            return self._timeline

    def restore(self, timeline: PulseTimeline) -> None:
        """The timeline a previous run of this session saved (same boot, same clock)."""
        with self._lock:
            self._timeline = timeline
        self._ready.set()

    @property
    def timeline(self) -> PulseTimeline | None:
        return self._timeline

    def pulses_emitted(self, now_ns: int) -> int:
        """Pulses so far: those heard, else the timeline's count by ``now_ns``."""
        if self.hears_pulses:
            return 0 if self.newest_pulse is None else self.newest_pulse + 1
        return 0 if self._timeline is None else self._timeline.emitted_by(now_ns)

    def note_count(self, count: int, asked_ns: int, answered_ns: int) -> int:
        """A counting trigger box said it had emitted ``count`` pulses, at some moment
        between ``asked_ns`` and ``answered_ns`` (host clock). Its count is authoritative
        (DESIGN.md): a timeline that counted otherwise over the whole interval is shifted
        by whole periods to agree. Returns the disagreement in pulses (> 0: the timeline
        had counted more), 0 where it agreed, there is no timeline yet, or the host hears
        the pulses themselves (each pulse heard is then exact: nothing to correct).
        """
        if not isinstance(count, int) or isinstance(count, bool) or count < 0:
            raise ValueError(f"pulse count must be an integer >= 0, got {count!r}")
        if answered_ns < asked_ns:
            raise ValueError(f"trigger count answered at {answered_ns} ns, before it was asked at {asked_ns} ns")
        with self._lock:
            timeline = self._timeline
            if timeline is None or self.hears_pulses:
                return 0
            low, high = timeline.emitted_by(asked_ns), timeline.emitted_by(answered_ns)
            if low <= count <= high:  # the box counted within the interval the timeline spans
                timeline.pulses_counted = count
                return 0
            return timeline.note_count(count, asked_ns if count < low else answered_ns)

    def close(self) -> None:
        if self._subscription is not None:
            self._subscription.close()
