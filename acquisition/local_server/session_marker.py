"""The active-session marker ``VOLUME/.HOST.active.json``: written at ``configure`` (and
again at ``start``, with the start time), removed at ``stop``; a daemon started with it
present resumes that session (docs/local_server.md, "kill -9 and restart")."""

from __future__ import annotations

import json
import logging
import pathlib

from acquisition.local_server.host_manifest import SessionFacts, metadata_from
from acquisition.storage.session_folder import write_json_atomically

log = logging.getLogger(__name__)


class SessionMarker:
    def __init__(self, volume: pathlib.Path, host: str) -> None:
        self.volume, self.host = volume, host
        self.path = volume / f".{host}.active.json"

    def folder(self, session: str) -> pathlib.Path:
        return self.volume / session / self.host

    def write(self, facts: SessionFacts) -> None:
        write_json_atomically(self.path, {"session": facts.session, "folder": str(self.folder(facts.session)),
                                          "facts": facts.to_dict()})

    def remove(self) -> None:
        self.path.unlink(missing_ok=True)

    def read(self) -> tuple[str, SessionFacts] | None:
        """The session a previous daemon did not stop and its facts, None where there is
        none (or the marker is unreadable); facts that do not load leave the metadata empty."""
        try:
            marker = json.loads(self.path.read_text())
            session = marker["session"]
        except FileNotFoundError:
            return None
        except (ValueError, KeyError, TypeError) as exc:
            log.error("%s: unreadable (%s); not resuming", self.path, exc)
            return None
        try:
            facts = SessionFacts.from_dict(marker.get("facts") or {"session": session})
        except (KeyError, TypeError, ValueError) as exc:
            log.error("%s: unreadable session facts (%s); the manifest will lack metadata", self.path, exc)
            facts = SessionFacts(session, metadata_from({}), None, None)
        return session, facts
