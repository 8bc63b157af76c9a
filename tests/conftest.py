"""Shared fixtures. System tests (real processes, ptys, sockets, fake cameras) are marked ``system``."""

from __future__ import annotations

import os
import pathlib
import stat

import pytest

REPO = pathlib.Path(__file__).resolve().parents[1]
# Public reference data the tests need, kept in the repository (with its licence, see the
# README there) so that a fresh clone with nothing beside it passes.
REFERENCE_DATA = REPO / "tests" / "data" / "reference"


@pytest.fixture(scope="session")
def shared_data() -> pathlib.Path:
    """The in-repository reference data folder (tests/data/reference)."""
    return REFERENCE_DATA


@pytest.fixture
def null_device(tmp_path: pathlib.Path) -> pathlib.Path:
    """A character device to aim an output at. As root, a null device of the test's own (so
    a regression could never replace the real /dev/null, which every process needs);
    otherwise /dev/null itself, which a non-root process cannot replace."""
    if os.geteuid() != 0:
        return pathlib.Path("/dev/null")
    node = tmp_path / "null"
    os.mknod(node, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    return node


# --- CI: a missing transport must not pass as a green run --------------------------------
# Tests of real transports (Aravis fake cameras, viky.cti, avr-gcc/simavr, loopback
# addresses) skip with a reason when their stack is absent, which is right on a
# developer's laptop but would hide lost coverage in CI. With OMS_REQUIRE_TRANSPORTS=1
# (.ci/run sets it) any skip except those of features a test device lacks by design
# fails the session.
INTRINSIC_SKIPS = (
    "has no user-defined name",  # viky devices carry no DeviceUserID
    "test device cannot be disconnected",  # viky cannot be unplugged
    "test devices have no user-defined name to share",  # viky devices carry no DeviceUserID
)
_environment_skips: list[str] = []


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    if report.skipped and os.environ.get("OMS_REQUIRE_TRANSPORTS") == "1":
        reason = str(report.longrepr[-1]) if isinstance(report.longrepr, tuple) else str(report.longrepr)
        if not any(marker in reason for marker in INTRINSIC_SKIPS):
            _environment_skips.append(f"{report.nodeid}: {reason}")


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    if _environment_skips:
        print("\nOMS_REQUIRE_TRANSPORTS=1 but tests skipped for want of their environment:")
        for line in _environment_skips:
            print(f"  {line}")
        session.exitstatus = pytest.ExitCode.TESTS_FAILED
