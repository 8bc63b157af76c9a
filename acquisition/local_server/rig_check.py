"""``configure``'s rig against the one the daemon was started with (``--rig``): a
difference in anything this host records by is refused, naming it (docs/local_server.md,
"The rig the global server sends")."""

from __future__ import annotations

import enum
import tomllib

from acquisition.manifest import settings_dict
from acquisition.rig_model import RigFile
from acquisition.rigfile import parse_rig


def rig_difference(rig: RigFile, host: str, rig_toml: str) -> str | None:
    """What the rig text the global server sent says differently for ``host`` from ``rig``
    (its cameras, their serials, backends and settings; the trigger; storage; [sync]),
    None where nothing this host records by differs."""
    sent_name = "the global server's rig"
    try:
        sent = parse_rig(tomllib.loads(rig_toml), sent_name)
    except (tomllib.TOMLDecodeError, ValueError) as exc:
        return f"{sent_name} does not load: {exc}"
    mine = {c.name: c for c in rig.cameras_on(host)}
    theirs = {c.name: c for c in sent.cameras_on(host)}
    if set(mine) != set(theirs):
        return (f"{sent_name} gives host {host} cameras {', '.join(sorted(theirs)) or 'none'}; "
                f"this host's rig gives it {', '.join(sorted(mine))}")
    for name, c in mine.items():
        o = theirs[name]
        for key in ("serial", "backend", "cti", "address", "source", "scene_seed"):
            if getattr(c, key) != getattr(o, key):
                return f"camera {name}: {key} {_shown(getattr(o, key))} in {sent_name}, {_shown(getattr(c, key))} here"
        here, there = settings_dict(c.settings), settings_dict(o.settings)
        for key in here:
            if here[key] != there.get(key):
                return f"camera {name}: setting {key} {there.get(key)!r} in {sent_name}, {here[key]!r} here"
    for what, a, b in (("[trigger]", rig.trigger, sent.trigger), ("[storage] mode/encoding",
                       (rig.storage.mode, rig.storage.encoding, rig.storage.jpeg_quality),
                       (sent.storage.mode, sent.storage.encoding, sent.storage.jpeg_quality)),
                       ("[sync]", rig.sync, sent.sync)):
        if a != b:
            return f"{what} differs: {_shown(b)} in {sent_name}, {_shown(a)} here"
    return None


def _shown(value) -> str:
    return repr(value.value) if isinstance(value, enum.Enum) else repr(value)
