"""Fake GigE Vision cameras hosted in Python processes, one loopback address each.

``python -m acquisition.cameras.aravis_fake --address 127.0.0.2 --serial S`` runs one
``Aravis.GvFakeCamera`` until its stdin closes. Each byte ``p`` read from stdin is one
trigger pulse: it sets the fake camera's trigger latch register (0x30c), which the
camera polls at ``--trigger-hz``. Its GenICam description is derived at run time from
the one built into libaravis, so that TriggerSource=Line0 is the armed source: a client
configures Line0, exactly as on a real rig, and the pulses expose frames.

``--ttl-wire ENDPOINT`` wires the camera's Line0 to the simulated TTL wire as well
(``trigger.ttl_wire``): every pulse that arrives sets the latch, so a pulse source in
another process (the sim bus, a serial emulator) exposes frames, and a pulse lost on the
wire is a frame never taken.

``FakeCameraProcess`` starts, probes (GVCP read over UDP), pulses, kills and reaps one
such process by PID, for test fixtures and the benchmark.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import select
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from acquisition.cameras.gvcp import device_answers
from trigger.ttl_wire import TtlWireReceiver

log = logging.getLogger(__name__)

GENAPI_NS = "http://www.genicam.org/GenApi/Version_1_0"
TRIGGER_LATCH_REGISTER = 0x30C  # ARV_FAKE_CAMERA_REGISTER_TRIGGER_SOFTWARE
# the TriggerSource register value the fake camera treats as armed (its "Software")
ARMED_SOURCE_VALUE = 1
SOURCE_VALUES = {"Line0": ARMED_SOURCE_VALUE, "Software": 0, "Line1": 2}
USER_ID_ADDRESS = 0xE8  # GigE Vision bootstrap: user-defined name, 16 bytes
SERIAL_ADDRESS = 0xD8  # GigE Vision bootstrap: serial number, 16 bytes
READY_LINE = "ready"
PULSE = b"p"


def _q(tag: str) -> str:
    return f"{{{GENAPI_NS}}}{tag}"


def _element(tag: str, attributes: dict[str, str], children: dict[str, str]) -> ET.Element:
    element = ET.Element(_q(tag), attributes)
    for child_tag, text in children.items():
        ET.SubElement(element, _q(child_tag)).text = text
    return element


def derive_genicam_xml(builtin_xml: str) -> str:
    """The fake camera's description with SFNC features a rig configures.

    TriggerSource entries become Line0 (armed), Line1 (never pulsed) and Software;
    ExposureTime and Gain (SFNC floats) alias the fake's ExposureTimeAbs and GainRaw
    registers; DeviceSerialNumber and DeviceUserID read the bootstrap strings.
    """
    ET.register_namespace("", GENAPI_NS)
    root = ET.fromstring(builtin_xml)
    by_name = {el.get("Name"): el for el in root if el.get("Name")}
    source = by_name.get("TriggerSource")
    if source is None or "ExposureTimeAbsConverter" not in by_name or "GainRawRegister" not in by_name:
        raise RuntimeError("libaravis's fake-camera description lacks TriggerSource, ExposureTimeAbs or GainRaw")
    for entry in source.findall(_q("EnumEntry")):
        source.remove(entry)
    for position, (name, value) in enumerate(SOURCE_VALUES.items()):
        source.insert(position + 1, _element(
            "EnumEntry", {"Name": name, "NameSpace": "Standard"}, {"Value": str(value)}))
    extra = [
        _element("Float", {"Name": "ExposureTime", "NameSpace": "Standard"},
                 {"pValue": "ExposureTimeAbsConverter", "Min": "10.0", "Max": "10000000.0", "Unit": "us"}),
        _element("Converter", {"Name": "OmsGainConverter", "NameSpace": "Custom"},
                 {"FormulaTo": "FROM", "FormulaFrom": "TO", "pValue": "GainRawRegister"}),
        _element("Float", {"Name": "Gain", "NameSpace": "Standard"},
                 {"pValue": "OmsGainConverter", "Min": "0.0", "Max": "10.0", "Unit": "dB"}),
        _element("StringReg", {"Name": "DeviceSerialNumber", "NameSpace": "Standard"},
                 {"Address": hex(SERIAL_ADDRESS), "Length": "16", "AccessMode": "RO", "pPort": "Device"}),
        _element("StringReg", {"Name": "DeviceUserID", "NameSpace": "Standard"},
                 {"Address": hex(USER_ID_ADDRESS), "Length": "16", "AccessMode": "RW", "pPort": "Device"}),
    ]
    for element in extra:
        root.append(element)
    return ET.tostring(root, encoding="unicode", xml_declaration=True)


# -- the camera process ----------------------------------------------------------------


def serve(
    address: str, serial: str, user_id: str, trigger_hz: float, ttl_wire: str | None = None
) -> int:
    import gi

    gi.require_version("Aravis", "0.8")
    from gi.repository import Aravis

    builtin = Aravis.FakeCamera.new(serial).get_genicam_xml()
    builtin_xml = builtin[0] if isinstance(builtin, tuple) else builtin
    with tempfile.NamedTemporaryFile("w", suffix=".xml", prefix="oms-fake-") as xml_file:
        xml_file.write(derive_genicam_xml(builtin_xml))
        xml_file.flush()
        camera = Aravis.GvFakeCamera.new_full(address, serial, xml_file.name)
        if camera is None or not camera.is_running():
            print(f"fake camera {serial}: failed to start on {address}", file=sys.stderr)
            return 1
        fake = camera.get_fake_camera()
        fake.set_trigger_frequency(trigger_hz)
        if user_id:
            # write_memory takes a raw pointer (not callable from Python): 4 registers instead
            name = user_id.encode()[:15].ljust(16, b"\0")
            for offset in range(0, 16, 4):
                (word,) = struct.unpack(">I", name[offset:offset + 4])
                fake.write_register(USER_ID_ADDRESS + offset, word)
        latch_lock = threading.Lock()  # stdin and the wire both set the latch

        def latch(*_pulse: object) -> None:
            with latch_lock:
                fake.write_register(TRIGGER_LATCH_REGISTER, 1)

        line0 = _wire_line0(ttl_wire, serial, latch)
        print(READY_LINE, flush=True)
        stdin = sys.stdin.buffer.raw if hasattr(sys.stdin.buffer, "raw") else sys.stdin.buffer
        try:
            while True:
                chunk = stdin.read(64)
                if not chunk:  # the parent closed our stdin: stop
                    break
                if PULSE in chunk:  # pulses that arrived together latch once
                    latch()
        finally:
            if line0 is not None:
                line0.close()
        del camera  # stops the camera's threads and closes its sockets
    return 0


def _wire_line0(endpoint: str | None, serial: str, latch: Callable[..., None]) -> TtlWireReceiver | None:
    """A receiver of the simulated TTL wire whose pulses set the latch (None: no wire)."""
    if endpoint is None:
        return None
    receiver = TtlWireReceiver(endpoint, name=f"fake camera {serial} Line0")
    receiver.subscribe(latch)
    return receiver


# -- the parent side -------------------------------------------------------------------


@dataclass(frozen=True)
class FakeCameraSpec:
    address: str
    serial: str
    user_id: str = ""
    trigger_hz: float = 200.0
    ttl_wire: str | None = None  # Line0 also on the simulated TTL wire at this endpoint


class FakeCameraProcess:
    """One fake camera in a child process; stop() or kill() reaps it."""

    def __init__(self, spec: FakeCameraSpec) -> None:
        self.spec = spec
        self._process: subprocess.Popen[bytes] | None = None

    @property
    def pid(self) -> int | None:
        return None if self._process is None else self._process.pid

    @property
    def running(self) -> bool:
        return self._process is not None and self._process.poll() is None

    def start(self, timeout_s: float = 15.0) -> None:
        self.spawn()
        self.await_ready(timeout_s)

    def spawn(self) -> None:
        """Start the process; ``await_ready`` then waits for it (spawn several, then wait)."""
        command = [
            sys.executable, "-m", "acquisition.cameras.aravis_fake",
            "--address", self.spec.address, "--serial", self.spec.serial,
            "--user-id", self.spec.user_id, "--trigger-hz", str(self.spec.trigger_hz),
        ]
        if self.spec.ttl_wire is not None:
            command += ["--ttl-wire", self.spec.ttl_wire]
        self._process = subprocess.Popen(
            command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )

    def await_ready(self, timeout_s: float = 15.0) -> None:
        """Wait for the ready line, then for a GVCP answer; on failure kill, reap and raise."""
        try:
            self._await_ready(timeout_s)
        except Exception:
            self.kill()
            raise

    def _await_ready(self, timeout_s: float) -> None:
        process = self._process
        assert process is not None and process.stdout is not None
        deadline = time.monotonic() + timeout_s
        ready, _, _ = select.select([process.stdout], [], [], timeout_s)
        line = process.stdout.readline().decode().strip() if ready else ""
        if line != READY_LINE:
            process.wait(timeout=max(0.1, deadline - time.monotonic()))
            error = process.stderr.read().decode().strip() if process.stderr else ""
            raise RuntimeError(
                f"fake camera {self.spec.serial} on {self.spec.address} did not start "
                f"(exit status {process.returncode}): {error or 'no output'}"
            )
        # the camera may say it runs and still not answer ("Failed to start camera"):
        while not device_answers(self.spec.address):
            if time.monotonic() > deadline:
                raise RuntimeError(
                    f"fake camera {self.spec.serial} on {self.spec.address} does not answer GVCP"
                )

    def pulse(self) -> None:
        process = self._process
        if process is None or process.stdin is None or process.poll() is not None:
            return  # a killed camera sees no more pulses, like an unplugged one
        try:
            process.stdin.write(PULSE)
            process.stdin.flush()
        except BrokenPipeError:
            log.debug("fake camera %s exited; pulse not delivered", self.spec.serial)

    def stop(self, timeout_s: float = 5.0) -> None:
        """Close its stdin (a clean exit), then reap; kill if it does not exit."""
        process = self._process
        if process is None:
            return
        if process.stdin is not None and not process.stdin.closed:
            try:
                process.stdin.close()
            except BrokenPipeError:
                log.debug("fake camera %s had already exited", self.spec.serial)
        try:
            process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            log.warning("fake camera %s (pid %d) did not exit; killing it", self.spec.serial, process.pid)
            self.kill()
        self._close_pipes()

    def kill(self) -> None:
        """SIGKILL by PID (an unplugged camera) and reap it."""
        process = self._process
        if process is None:
            return
        if process.poll() is None:
            os.kill(process.pid, signal.SIGKILL)
        process.wait()
        self._close_pipes()

    def _close_pipes(self) -> None:
        process = self._process
        if process is None:
            return
        for pipe in (process.stdin, process.stdout, process.stderr):
            if pipe is not None and not pipe.closed:
                try:
                    pipe.close()
                except BrokenPipeError:
                    log.debug("pipe of fake camera %s already broken", self.spec.serial)


def start_fleet(specs: list[FakeCameraSpec], timeout_s: float = 20.0) -> list[FakeCameraProcess]:
    """Start one process per spec, in parallel; if any fails, every one is reaped."""
    cameras = [FakeCameraProcess(spec) for spec in specs]
    try:
        for camera in cameras:
            camera.spawn()
        for camera in cameras:
            camera.await_ready(timeout_s)
    except Exception:
        stop_fleet(cameras)
        raise
    return cameras


def stop_fleet(cameras: list[FakeCameraProcess]) -> None:
    for camera in cameras:
        camera.stop()


def fake_pattern(width: int, height: int, frame_id: int, exposure_us: float, gain: float) -> np.ndarray:
    """The Mono8 image libaravis's fake camera sends (its built-in diagonal ramp):
    clamp(((x + y + frame id) mod 255) * (1 + gain + log10(exposure / 10 ms)), 0, 255)."""
    y, x = np.indices((height, width))
    scale = 1.0 + gain + math.log10(exposure_us / 10000.0)
    return np.clip(((x + y + frame_id) % 255) * scale, 0, 255).astype(np.uint8)


class PulseTrain:
    """A timer thread that pulses every camera at ``rate_hz`` while entered.

    Stands in for the TTL pulse generator: each pulse sets every camera's trigger latch.
    Counts the pulses it sent (``count``) and keeps their wall-clock times (``times_ns``,
    time.time_ns, the clock the fake cameras stamp frames with) to match frames to pulses.
    """

    def __init__(self, cameras: list[FakeCameraProcess], rate_hz: float) -> None:
        if not rate_hz > 0:
            raise ValueError(f"pulse rate must be > 0 Hz, got {rate_hz!r}")
        self.cameras = cameras
        self.period_s = 1.0 / rate_hz
        self.count = 0
        self.times_ns: list[int] = []
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _run(self) -> None:
        next_at = time.monotonic()
        while not self._stop.is_set():
            self.times_ns.append(time.time_ns())
            for camera in self.cameras:
                camera.pulse()
            self.count += 1
            next_at += self.period_s
            self._stop.wait(max(0.0, next_at - time.monotonic()))

    def __enter__(self) -> PulseTrain:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="fake-pulse-train", daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
            self._thread = None


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="host one fake GigE Vision camera until stdin closes")
    parser.add_argument("--address", required=True, help="loopback address, e.g. 127.0.0.2")
    parser.add_argument("--serial", required=True)
    parser.add_argument("--user-id", default="")
    parser.add_argument("--trigger-hz", type=float, default=200.0, help="how often triggers are polled")
    parser.add_argument("--ttl-wire", metavar="ENDPOINT", help="also take Line0 pulses from the simulated TTL wire")
    args = parser.parse_args(argv)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    return serve(args.address, args.serial, args.user_id, args.trigger_hz, args.ttl_wire)


if __name__ == "__main__":
    sys.exit(main())
