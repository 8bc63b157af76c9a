"""The one atomic writer every output goes through: whole files, the usual mode, safe
temporary names, and only a regular file is ever replaced."""

from __future__ import annotations

import os
import pathlib
import re
import socket
import stat

import pytest

from inference.geometry.atomic_write import (
    OutputPathError,
    atomic_write,
    write_bytes_atomic,
    write_text_atomic,
)


@pytest.fixture
def umask_022():
    previous = os.umask(0o022)
    yield
    os.umask(previous)


def test_new_file_gets_0666_less_the_umask(tmp_path: pathlib.Path, umask_022) -> None:
    write_bytes_atomic(tmp_path / "a.bin", b"abc")
    assert (tmp_path / "a.bin").read_bytes() == b"abc"
    assert stat.S_IMODE((tmp_path / "a.bin").stat().st_mode) == 0o644
    os.umask(0o077)
    write_text_atomic(tmp_path / "b.txt", "é\n", durable=False)
    assert stat.S_IMODE((tmp_path / "b.txt").stat().st_mode) == 0o600
    assert (tmp_path / "b.txt").read_bytes() == "é\n".encode()


def test_a_replaced_file_keeps_its_mode(tmp_path: pathlib.Path, umask_022) -> None:
    target = tmp_path / "out.npz"
    target.write_bytes(b"old")
    target.chmod(0o640)
    write_bytes_atomic(target, b"new")
    assert target.read_bytes() == b"new" and stat.S_IMODE(target.stat().st_mode) == 0o640


def test_a_failing_block_leaves_the_target_and_no_temporary(tmp_path: pathlib.Path) -> None:
    target = tmp_path / "out.bin"
    target.write_bytes(b"old")
    with pytest.raises(RuntimeError, match=r"^half way$"), atomic_write(target) as handle:
        handle.write(b"partial")
        raise RuntimeError("half way")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["out.bin"]


def test_a_missing_folder_is_named_without_the_temporary_name(tmp_path: pathlib.Path) -> None:
    target = tmp_path / "absent" / "out.npz"
    message = f"cannot write {str(target)!r}: folder {str(target.parent)!r} does not exist"
    with pytest.raises(OutputPathError, match=f"^{re.escape(message)}$"):
        write_bytes_atomic(target, b"x")


def test_an_unwritable_folder_is_named_without_the_temporary_name(tmp_path: pathlib.Path) -> None:
    if os.geteuid() == 0:
        folder = pathlib.Path("/proc")  # even root cannot create files there
        target = folder / "oms-out.npz"
    else:
        folder = tmp_path / "ro"
        folder.mkdir(mode=0o500)
        target = folder / "out.npz"
    with pytest.raises(OutputPathError, match=f"^cannot write {re.escape(repr(str(target)))}: [^.]+$") as info:
        write_bytes_atomic(target, b"x")
    assert ".tmp" not in str(info.value)


@pytest.mark.parametrize("kind", ["fifo", "folder", "symlink", "socket"])
def test_only_a_regular_file_is_replaced(tmp_path: pathlib.Path, kind: str) -> None:
    target = tmp_path / "out"
    described = {"fifo": "a FIFO", "folder": "a folder", "symlink": "a symbolic link", "socket": "a socket"}
    sock = None
    if kind == "fifo":
        os.mkfifo(target)
    elif kind == "folder":
        target.mkdir()
    elif kind == "symlink":
        (tmp_path / "real").write_text("keep")
        target.symlink_to(tmp_path / "real")
    else:
        sock = socket.socket(socket.AF_UNIX)
        sock.bind(str(target))
    try:
        message = (
            f"cannot write {str(target)!r}: it exists and is {described[kind]}; "
            "an output replaces only a regular file"
        )
        with pytest.raises(OutputPathError, match=f"^{re.escape(message)}$"):
            write_bytes_atomic(target, b"x")
    finally:
        if sock is not None:
            sock.close()
    assert {p.name for p in tmp_path.iterdir()} <= {"out", "real"}


def test_a_device_node_is_never_replaced(null_device: pathlib.Path) -> None:
    # Run as root, os.replace would turn the device node into a regular file.
    node = null_device
    before = os.lstat(node)
    message = f"cannot write {str(node)!r}: it exists and is a character device; an output replaces only a regular file"
    with pytest.raises(OutputPathError, match=f"^{re.escape(message)}$"):
        write_bytes_atomic(node, b"x")
    after = os.lstat(node)
    assert stat.S_ISCHR(after.st_mode) and after.st_rdev == before.st_rdev


def test_a_predictable_temporary_name_is_not_followed(tmp_path: pathlib.Path) -> None:
    victim = tmp_path / "victim"
    victim.write_text("precious")
    target = tmp_path / "out.npz"
    for name in (f"{target.name}.tmp-{os.getpid()}", f"{target.name}.tmp", f".{target.name}.tmp"):
        os.symlink(victim, tmp_path / name)
    write_bytes_atomic(target, b"data")
    assert victim.read_text() == "precious" and target.read_bytes() == b"data"
