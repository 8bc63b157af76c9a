"""oms local-server finds its CURVE keys where the global server and the operator's commands do."""

from __future__ import annotations

import pathlib
import threading

import pytest

from global_server.cli import main


@pytest.mark.parametrize("where", ["OMS_KEYS", "beside the rig"])
def test_the_key_folder_is_found_like_the_global_servers(
    where: str, tmp_path: pathlib.Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["sim", "rig", "--cameras", "2", "--out", str(tmp_path / "rig")]) == 0
    capsys.readouterr()
    keys = tmp_path / "elsewhere" if where == "OMS_KEYS" else tmp_path / "rig" / "keys"
    keys.mkdir()  # an empty folder: found, then refused for want of the key files
    monkeypatch.delenv("OMS_KEYS", raising=False)
    if where == "OMS_KEYS":
        monkeypatch.setenv("OMS_KEYS", str(keys))
    assert main(["local-server", "--rig", str(tmp_path / "rig" / "RIG.toml"), "--host", "local1"]) == 2
    assert capsys.readouterr().err == (
        f"oms local-server: error: {keys}/client.key_secret: no such key file (make keys with 'oms keys init DIR')\n"
    )
    # refused before anything was opened: no wire, bus or control thread stays behind
    assert [t.name for t in threading.enumerate() if t.name.startswith(("ttl-wire", "local-server"))] == []
