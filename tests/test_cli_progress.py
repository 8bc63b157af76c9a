"""Progress bars of the commands that run for more than a few seconds: drawn on a
terminal, silent in a pipe and with --quiet."""

from __future__ import annotations

import io
import sys

import pytest

from global_server import cli


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


CHECK = ["cameras", "check", "SIM-0001", "--backend", "sim", "--frames", "3"]


@pytest.mark.parametrize(("extra", "drawn"), [([], True), (["--quiet"], False)])
def test_cameras_check_shows_a_grab_bar_on_a_terminal(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], extra: list[str], drawn: bool
) -> None:
    terminal = _Terminal()
    monkeypatch.setattr(sys, "stderr", terminal)
    cli.main([*CHECK, *extra])
    assert ("grabbing SIM-0001:" in terminal.getvalue()) is drawn
    assert "camera SIM-0001: 3 frames" in capsys.readouterr().out


def test_no_bar_when_stderr_is_not_a_terminal(capsys: pytest.CaptureFixture[str]) -> None:
    cli.main(CHECK)
    assert "grabbing" not in capsys.readouterr().err


def test_verbose_counts_at_every_depth() -> None:
    parser = cli.build_parser()
    args = parser.parse_args(["-v", "sim", "-v", "render", "-v", "--frames", "1", "--out", "x"])
    assert cli._verbosity(args) == 3
