"""The trigger generator of the host the rig's ``[trigger]`` names: opened (the sim bus is
published on the TTL wire), armed, started, stopped and asked its status for the daemon's
``trigger_*`` commands, and its count polled on a thread of its own while recording."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

from acquisition.rig_model import RigFile, TriggerDevice
from global_server.protocol.control import CommandFailed
from global_server.protocol.messages import ErrorCode, TriggerStatusReport
from trigger.protocol import (
    TriggerConfig,
    TriggerError,
    TriggerGenerator,
    TriggerState,
    TriggerStatus,
)

log = logging.getLogger(__name__)

# (pulses the box counted, asked ns, answered ns) -> None: the host's pulse timeline
CountSink = Callable[[int, int, int], None]


class TriggerPort:
    """The generator (opened at first use, except the sim bus, which is opened at once and
    published on ``ttl_endpoint``); ``generator`` may be replaced (tests do)."""

    def __init__(self, rig: RigFile, host: str, ttl_endpoint: str) -> None:
        self.rig, self.host = rig, host
        self.owns_trigger = rig.trigger.host == host
        self.generator: TriggerGenerator | None = None
        self.wire_publisher = None
        self._lock = threading.Lock()  # the generator's port: commands vs the count poll
        if self.owns_trigger and rig.trigger.device is TriggerDevice.SIM:
            from trigger.sim_bus import SimulatedTriggerBus
            from trigger.ttl_wire import TtlWirePublisher

            self.generator = SimulatedTriggerBus()
            try:
                self.wire_publisher = TtlWirePublisher(ttl_endpoint)
                self.wire_publisher.attach(self.generator)
            except BaseException:
                self.close()  # the bus does not outlive a wire that did not open
                raise

    def close(self) -> None:
        if self.generator is not None:
            self.generator.close()
        if self.wire_publisher is not None:
            self.wire_publisher.close()

    def _generator(self) -> TriggerGenerator:
        if not self.owns_trigger:
            raise CommandFailed(ErrorCode.UNSUPPORTED,
                                f"host {self.host} does not own the trigger (host {self.rig.trigger.host!r} does)")
        if self.generator is None:
            from trigger.factory import open_generator

            t = self.rig.trigger
            try:
                self.generator = open_generator(t.device.value, port=t.port)
            except (TriggerError, OSError, ValueError) as exc:
                raise CommandFailed(ErrorCode.FAILED, f"trigger {t.device.value} on {t.port}: {exc}") from exc
        return self.generator

    def arm(self, rate_hz: float, duty_cycle: float) -> None:
        generator = self._generator()
        try:
            generator.configure(TriggerConfig(rate_hz=rate_hz, duty_cycle=duty_cycle))
            generator.arm()
        except (TriggerError, ValueError) as exc:
            raise CommandFailed(ErrorCode.FAILED, f"trigger arm: {exc}") from exc

    def start(self, pulses: int | None) -> None:
        generator = self._generator()
        if self.wire_publisher is not None:
            self.wire_publisher.wait_for_subscribers(1, 2.0)
        try:
            generator.start(pulses)
        except (TriggerError, ValueError) as exc:
            raise CommandFailed(ErrorCode.FAILED, f"trigger start: {exc}") from exc

    def stop(self) -> None:
        try:
            self._generator().stop()
        except TriggerError as exc:
            raise CommandFailed(ErrorCode.FAILED, f"trigger stop: {exc}") from exc

    def report(self, sink: CountSink) -> TriggerStatusReport:
        generator = self._generator()
        try:
            s = self.read(generator, sink)
        except TriggerError as exc:
            raise CommandFailed(ErrorCode.FAILED, f"trigger status: {exc}") from exc
        return TriggerStatusReport(s.state.value, s.rate_hz, s.pulses_requested, s.pulses_emitted, s.counts_pulses,
                                   list(s.errors), s.detail)

    def read(self, generator: TriggerGenerator, sink: CountSink) -> TriggerStatus:
        """The generator's status; a counting box's count while it runs goes to ``sink``
        (the host's pulse timeline: its count is authoritative, DESIGN.md)."""
        with self._lock:
            asked = time.monotonic_ns()
            status = generator.status()
            answered = time.monotonic_ns()
        if (status.counts_pulses and status.pulses_emitted is not None
                and status.state is TriggerState.RUNNING):
            sink(status.pulses_emitted, asked, answered)
        return status

    def count_loop(self, done: threading.Event, interval_s: float, recording: Callable[[], bool],
                   sink: CountSink, alarm: Callable[[str], None]) -> None:
        """Every ``interval_s`` until ``done``, while ``recording()``: the generator's count.
        A device that says it cannot count (the 33120A) is not asked again."""
        while not done.wait(interval_s):
            try:
                generator = self.generator
                if generator is None or not recording():
                    continue
                try:
                    status = self.read(generator, sink)
                except TriggerError as exc:
                    alarm(f"trigger status: {exc}")
                    continue
                if not status.counts_pulses:
                    return
            except Exception:  # the count poll never stops the daemon
                log.exception("trigger count poll failed")
