"""Camera backends by name: lazy import, conformance checked when a backend is loaded."""

from __future__ import annotations

import sys
import types
from collections.abc import Iterator

import pytest

from acquisition.cameras import registry
from acquisition.cameras.protocol import CameraBackend, DeviceInfo
from acquisition.cameras.registry import (
    BackendUnavailable,
    create_backend,
    load_backend_class,
    register_backend,
    unavailable_reason,
)


@pytest.fixture
def scratch_registry(monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    backends = dict(registry.BACKENDS)
    monkeypatch.setattr(registry, "BACKENDS", backends)
    module = types.ModuleType("oms_test_backends")

    class GoodBackend:
        name = "good"

        def discover(self) -> list[DeviceInfo]:
            return []

        def open(self, serial_or_user_id: str) -> object:
            raise NotImplementedError

        def close(self) -> None:
            pass

    class Misnamed(GoodBackend):
        name = "other"

    class NoOpen:
        name = "noopen"

        def discover(self) -> list[DeviceInfo]:
            return []

        def close(self) -> None:
            pass

    class NoClose:
        name = "noclose"

        def discover(self) -> list[DeviceInfo]:
            return []

        def open(self, serial_or_user_id: str) -> object:
            raise NotImplementedError

    module.GoodBackend = GoodBackend  # type: ignore[attr-defined]
    module.Misnamed = Misnamed  # type: ignore[attr-defined]
    module.NoOpen = NoOpen  # type: ignore[attr-defined]
    module.NoClose = NoClose  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "oms_test_backends", module)
    yield backends


def test_the_three_backends_are_named() -> None:
    assert registry.backend_names() == ("harvesters", "aravis", "sim")


def test_an_unknown_backend_name_lists_the_known_ones() -> None:
    with pytest.raises(
        ValueError, match=r"^camera backend must be one of harvesters, aravis, sim, got 'gige'$"
    ):
        load_backend_class("gige")


def test_a_conforming_backend_registers_and_loads(scratch_registry: dict[str, str]) -> None:
    register_backend("good", "oms_test_backends:GoodBackend")
    backend = create_backend("good")
    assert isinstance(backend, CameraBackend)
    assert unavailable_reason("good") is None


def test_a_backend_whose_name_differs_is_refused(scratch_registry: dict[str, str]) -> None:
    register_backend("misnamed", "oms_test_backends:Misnamed")
    with pytest.raises(
        TypeError,
        match=(
            r"^camera backend 'misnamed' \(test_camera_registry\.scratch_registry\.<locals>\.Misnamed\) must have name = 'misnamed', has 'other'$"
        ),
    ):
        load_backend_class("misnamed")


def test_a_backend_without_open_is_refused(scratch_registry: dict[str, str]) -> None:
    register_backend("noopen", "oms_test_backends:NoOpen")
    with pytest.raises(
        TypeError,
        match=r"^camera backend 'noopen' \(test_camera_registry\.scratch_registry\.<locals>\.NoOpen\) lacks open$",
    ):
        load_backend_class("noopen")


def test_a_backend_without_close_is_refused(scratch_registry: dict[str, str]) -> None:
    register_backend("noclose", "oms_test_backends:NoClose")
    with pytest.raises(
        TypeError,
        match=r"^camera backend 'noclose' \(test_camera_registry\.scratch_registry\.<locals>\.NoClose\) lacks close$",
    ):
        load_backend_class("noclose")


def test_a_missing_stack_is_unavailable_with_the_reason(scratch_registry: dict[str, str]) -> None:
    register_backend("absent", "oms_no_such_module_xyz:Backend")
    with pytest.raises(
        BackendUnavailable,
        match=(
            r"^camera backend 'absent' is unavailable on this host: No module named 'oms_no_such_module_xyz'$"
        ),
    ):
        load_backend_class("absent")
    assert unavailable_reason("absent") is not None


def test_a_malformed_target_is_refused() -> None:
    with pytest.raises(
        ValueError,
        match=(
            r"^camera backend target must look like 'package\.module:Class', got 'acquisition/x\.py'$"
        ),
    ):
        register_backend("x", "acquisition/x.py")


def test_a_name_cannot_be_registered_twice_differently(scratch_registry: dict[str, str]) -> None:
    with pytest.raises(
        ValueError,
        match=(
            r"^camera backend 'aravis' is already registered as "
            r"'acquisition\.cameras\.aravis_backend:AravisBackend'$"
        ),
    ):
        register_backend("aravis", "oms_test_backends:GoodBackend")


@pytest.mark.parametrize("name", ["harvesters", "aravis", "sim"])
def test_each_shipped_backend_loads_where_its_stack_is_present(name: str) -> None:
    reason = unavailable_reason(name)
    if reason is not None:
        pytest.skip(reason)
    assert load_backend_class(name).name == name
