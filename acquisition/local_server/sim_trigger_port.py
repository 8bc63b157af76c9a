"""The trigger verbs of the simulated local server that owns the trigger: a
``SimulatedTriggerBus`` answering ``trigger_arm``/``start``/``stop``/``status``.

A mixin of :class:`~acquisition.local_server.sim_local_server.SimLocalServer` (rather than
an object of its own) so that the handlers stay the server's methods: tests slow one down
by patching ``SimLocalServer._trigger_stop``."""

from __future__ import annotations

from global_server.protocol import messages as m
from global_server.protocol.control import CommandFailed
from trigger.protocol import TriggerConfig
from trigger.sim_bus import SimulatedTriggerBus


class SimTriggerPort:
    """The control-plane handlers of one host's simulated trigger bus (``self._bus``)."""

    host: str
    _bus: SimulatedTriggerBus | None

    def _trigger_handlers(self) -> dict[type[m.Message], object]:
        return {
            m.TriggerArm: self._trigger_arm, m.TriggerStart: self._trigger_start,
            m.TriggerStop: self._trigger_stop, m.TriggerStatusRequest: self._trigger_status,
        }  # fmt: skip

    def _owned_bus(self) -> SimulatedTriggerBus:
        assert self._bus is not None  # the handlers are registered only when there is one
        return self._bus

    def _trigger_arm(self, msg: m.TriggerArm, peer: object) -> m.Message:
        bus = self._owned_bus()
        try:
            bus.configure(TriggerConfig(rate_hz=msg.rate_hz, duty_cycle=msg.duty_cycle))
        except ValueError as exc:
            raise CommandFailed(m.ErrorCode.FAILED, f"{self.host}: {exc}") from None
        bus.arm()
        return m.Ack(bus.status().state.value)

    def _trigger_start(self, msg: m.TriggerStart, peer: object) -> m.Message:
        bus = self._owned_bus()
        bus.start(msg.pulses)
        return m.Ack(bus.status().state.value)

    def _trigger_stop(self, msg: m.TriggerStop, peer: object) -> m.Message:
        bus = self._owned_bus()
        bus.stop()
        return m.Ack(bus.status().state.value)

    def _trigger_status(self, msg: m.TriggerStatusRequest, peer: object) -> m.Message:
        bus = self._owned_bus()
        s = bus.status()
        return m.TriggerStatusReport(
            s.state.value,
            s.rate_hz,
            s.pulses_requested,
            s.pulses_emitted,
            s.counts_pulses,
            tuple(s.errors),
            s.detail,
        )
