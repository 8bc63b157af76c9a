"""The ``oms`` entry point: every subcommand is listed and has --help."""

from __future__ import annotations

import argparse
import errno
import importlib.metadata
import pathlib

import pytest

from acquisition.cameras.protocol import CameraNotFound, ConfigurationRefused
from acquisition.config_schema import ConfigError
from global_server import cli
from global_server.cli.errors import CommandError, operator_input
from inference.geometry import studio_rig
from inference.geometry.atomic_write import OutputPathError
from inference.geometry.calibration_file import CalibrationError
from trigger.protocol import TriggerConfigurationError


def subcommands() -> list[str]:
    parser = cli.build_parser()
    action = next(a for a in parser._actions if a.dest == "command")
    return sorted(action.choices)


def test_help_lists_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    for name in ("demo", "triangulate", "sim", "cameras", "trigger", "rig"):
        assert name in subcommands()
        assert name in out


@pytest.mark.parametrize("name", subcommands())
def test_each_subcommand_has_help(name: str, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main([name, "--help"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out.startswith("usage: oms " + name)


# -- operator errors (exit 2, one line) versus internal errors (exit 1, a bug) ------------


def _with_command(monkeypatch: pytest.MonkeyPatch, func) -> None:
    """Make ``oms demo`` run ``func`` (a stand-in command that fails on purpose)."""
    real = cli.build_parser

    def build() -> argparse.ArgumentParser:
        parser = real()
        action = next(a for a in parser._actions if a.dest == "command")
        action.choices["demo"].set_defaults(func=func)
        return parser

    monkeypatch.setattr(cli, "build_parser", build)


def _raise(exc: BaseException):
    def func(args: argparse.Namespace) -> int:
        raise exc

    return func


def test_a_value_error_from_a_layer_is_an_internal_error(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("OMS_DEBUG", raising=False)
    _with_command(monkeypatch, _raise(ValueError("operands could not be broadcast\ntogether")))
    assert cli.main(["demo"]) == 1
    err = capsys.readouterr().err
    assert err == (
        "oms demo: internal error (a bug, please report it): ValueError: operands could not be "
        "broadcast / together [rerun with -v or OMS_DEBUG=1 for the traceback]\n"
    )


@pytest.mark.parametrize("argv", [["-v", "demo"], ["demo", "-v"]])
def test_verbose_before_or_after_the_subcommand_shows_the_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], argv: list[str]
) -> None:
    monkeypatch.delenv("OMS_DEBUG", raising=False)
    _with_command(monkeypatch, _raise(KeyError("cam_9")))
    assert cli.main(argv) == 1
    err = capsys.readouterr().err
    assert err.startswith("Traceback (most recent call last):\n")
    assert err.endswith(
        "oms demo: internal error (a bug, please report it): KeyError: 'cam_9' [the traceback is above]\n"
    )


def test_oms_debug_shows_the_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("OMS_DEBUG", "1")
    _with_command(monkeypatch, _raise(OSError(5, "Input/output error")))
    assert cli.main(["demo"]) == 1
    assert "Traceback (most recent call last):" in capsys.readouterr().err


def test_os_error_on_an_internal_path_is_internal(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.delenv("OMS_DEBUG", raising=False)
    _with_command(monkeypatch, _raise(FileNotFoundError(2, "No such file or directory", "/usr/share/oms/model.onnx")))
    assert cli.main(["demo"]) == 1
    assert "internal error" in capsys.readouterr().err


def test_os_error_on_a_path_the_operator_named_is_theirs(
    tmp_path: pathlib.Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = tmp_path / "absent.npz"
    calibration = tmp_path / "c.toml"
    studio_rig(2).save(calibration)
    assert cli.main(["triangulate", str(calibration), str(missing), "-o", str(tmp_path / "o.npz")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("oms triangulate: error: ") and str(missing) in err and err.count("\n") == 1


@pytest.mark.parametrize(
    "exc",
    [
        CommandError("--frames must be at least 2, got 1"),
        ConfigError("rig.toml: [storage]: missing key 'volume'"),
        CalibrationError("c.toml: camera 'a': missing key 'matrix'"),
        OutputPathError("cannot write 'x/o.npz': folder 'x' does not exist"),
        ConfigurationRefused("camera 7 refused the configuration"),
        CameraNotFound("sim backend: no camera with serial or user id '9'"),
        TriggerConfigurationError("rate outside the range"),
        OSError(errno.ENOSPC, "No space left on device"),
    ],
    ids=lambda e: type(e).__name__,
)
def test_known_operator_errors_exit_2_with_one_line(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], exc: Exception
) -> None:
    monkeypatch.delenv("OMS_DEBUG", raising=False)
    _with_command(monkeypatch, _raise(exc))
    assert cli.main(["demo", "-vv"]) == 2
    assert capsys.readouterr().err == f"oms demo: error: {exc}\n"


def test_operator_input_turns_a_layer_check_into_a_command_error() -> None:
    with (
        pytest.raises(CommandError, match=r"^--rate: trigger rate_hz must be > 0, got -1$") as info,
        operator_input("--rate: "),
    ):
        raise ValueError("trigger rate_hz must be > 0, got -1")
    assert isinstance(info.value.__cause__, ValueError)


def test_version(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exit_info:
        cli.main(["--version"])
    assert exit_info.value.code == 0
    assert capsys.readouterr().out == f"oms {importlib.metadata.version('openmonkeystudio')}\n"


def _all_parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    found = []

    def walk(parser: argparse.ArgumentParser) -> None:
        found.append((parser.prog, parser))
        for action in parser._actions:
            if isinstance(action, argparse._SubParsersAction):
                for sub in dict.fromkeys(action.choices.values()):
                    walk(sub)

    walk(cli.build_parser())
    return found


@pytest.mark.parametrize(("prog", "parser"), _all_parsers(), ids=lambda p: p if isinstance(p, str) else "")
def test_help_shows_every_default_and_verbose(prog: str, parser: argparse.ArgumentParser) -> None:
    text = " ".join(parser.format_help().split())
    assert "-v, --verbose" in text
    for action in parser._actions:
        default = action.default
        if not action.option_strings or default in (None, False, argparse.SUPPRESS):
            continue
        if isinstance(action, argparse._CountAction | argparse._VersionAction | argparse._HelpAction):
            continue
        option = action.option_strings[-1]
        help_text = " ".join(parser._get_formatter()._expand_help(action).split())
        shown = {str(default), f"{default:g}" if isinstance(default, float) else str(default)}
        assert "default" in help_text and any(v in help_text for v in shown), f"{prog} {option}: {help_text!r}"


def test_sim_render_help_shows_its_defaults(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit):
        cli.main(["sim", "render", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert "the paper's rig) (default: 62)" in text
    assert "--pixel-format FORMAT Mono8, BayerRG8 or RGB8 (default: Mono8)" in text
