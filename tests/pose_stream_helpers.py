"""A publisher thread for pose-stream tests: pattern poses until stopped."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import numpy as np

from inference.stream import AnimalPose, PosePublisher


def pattern_animal(trigger_index: int, animal_id: int = 0) -> AnimalPose:
    """Position k of landmark j = index + 0.01 (3j + k); landmark 12 missing (as the Node test expects)."""
    positions = trigger_index + 0.01 * np.arange(39, dtype=float).reshape(13, 3)
    positions[12] = np.nan
    confidence = np.full(13, 0.5)
    confidence[12] = np.nan
    return AnimalPose(animal_id, positions, confidence, np.arange(13) % 4)


def wait_for_subscribers(publisher: PosePublisher, n: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while publisher.status().subscriptions < n:
        if time.monotonic() > deadline:
            raise TimeoutError(f"{n} subscribers did not subscribe within {timeout_s} s: {publisher.status()}")
        time.sleep(0.005)


@contextlib.contextmanager
def pumping(publisher: PosePublisher, period_s: float = 0.005) -> Iterator[threading.Event]:
    """Publish pattern poses (index 0, 1, ...) every ``period_s`` until the block ends."""
    stop = threading.Event()

    def pump() -> None:
        index = 0
        while not stop.is_set():
            publisher.publish(index, time.time_ns(), [pattern_animal(index)])
            index += 1
            stop.wait(period_s)

    thread = threading.Thread(target=pump, name="pose-pump")
    thread.start()
    try:
        yield stop
    finally:
        stop.set()
        thread.join()
