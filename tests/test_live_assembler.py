"""Per-trigger-index assembly with a deadline: complete, partial, late, workers gone."""

import numpy as np
import pytest

from inference.live.assembler import IndexAssembler
from inference.live.detections_wire import Detections, ViewDetection, WorkerStatus

MS = 1_000_000


def _report(host: str, k: int, cameras=("a",)) -> Detections:
    views = tuple(ViewDetection(f"{host}-{c}", np.zeros((13, 2)), np.ones(13)) for c in cameras)
    return Detections(host, f"{host}-1", k, k, 0, 0, views)


def _status(host: str) -> WorkerStatus:
    return WorkerStatus(host, f"{host}-1", 0, (f"{host}-a",), "CPUExecutionProvider", 0, 0, 0, 0)


def _both_live(a: IndexAssembler, now_ns: int = 0) -> None:
    """Both workers reported an earlier index (0), so both are waited for."""
    a.add(_report("h1", 0), now_ns, 0)
    a.add(_report("h2", 0), now_ns, 0)


def test_an_index_finishes_when_every_live_worker_reported():
    a = IndexAssembler(deadline_ms=30, worker_timeout_s=1)
    _both_live(a)
    assert a.add(_report("h1", 5), 1 * MS, 0) == []
    (done,) = a.add(_report("h2", 5, ("a", "b")), 2 * MS, 0)
    assert done.trigger_index == 5 and set(done.views) == {"h1-a", "h2-a", "h2-b"}
    assert a.status(2 * MS).complete == 2  # 0 (by h1 alone: h2 not yet heard from) and 5


def test_the_deadline_finishes_an_index_with_views_missing_and_later_reports_are_late():
    a = IndexAssembler(deadline_ms=30, worker_timeout_s=1)
    _both_live(a)
    a.add(_report("h1", 5), 1 * MS, 0)
    assert a.expire(20 * MS) == []
    (done,) = a.expire(31 * MS)
    assert done.hosts == {"h1"}
    assert a.add(_report("h2", 5), 32 * MS, 0) == []
    status = a.status(32 * MS)
    assert (status.partial, status.late) == (1, 2)  # late: h2 for 0 and 5


def test_a_newer_index_finishing_finishes_the_older_ones_first():
    a = IndexAssembler(deadline_ms=30, worker_timeout_s=1)
    _both_live(a)
    a.add(_report("h1", 5), 1 * MS, 0)
    a.add(_report("h1", 6), 2 * MS, 0)
    done = a.add(_report("h2", 6), 3 * MS, 0)
    assert [d.trigger_index for d in done] == [5, 6]


def test_a_silent_worker_is_not_waited_for_and_counts_again_when_back():
    a = IndexAssembler(deadline_ms=30, worker_timeout_s=0.1)
    _both_live(a)
    # h2 died at t=0: after 100 ms h1's report alone completes an index.
    (done,) = a.add(_report("h1", 9), 150 * MS, 0)
    assert done.hosts == {"h1"}
    assert a.add(_report("h2", 10), 160 * MS, 0) == []  # restarted; h1 has not sent 10 yet
    (done,) = a.add(_report("h1", 10), 160 * MS, 0)
    assert done.hosts == {"h1", "h2"}
    assert a.add(_report("h1", 11), 161 * MS, 0) == []  # h2 is waited for again
    assert [d.trigger_index for d in a.add(_report("h2", 11), 162 * MS, 0)] == [11]


def test_a_status_alone_does_not_make_a_worker_waited_for():
    a = IndexAssembler(deadline_ms=30, worker_timeout_s=1)
    a.add(_report("h1", 0), 0, 0)
    a.seen(_status("h2"), 0)  # h2 runs but has no frames yet
    assert [d.trigger_index for d in a.add(_report("h1", 1), 1 * MS, 0)] == [1]
    assert set(a.statuses()) == {"h2"}


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match=r"^deadline_ms must be > 0, got 0$"):
        IndexAssembler(deadline_ms=0)
    with pytest.raises(ValueError, match=r"^worker_timeout_s must be > 0, got -1$"):
        IndexAssembler(worker_timeout_s=-1)
