"""Provenance of an output: which version of the toolkit wrote it, from which command line, and when.

Every JSON sidecar carries it as ``"provenance": {"version", "command", "created"}`` (mrcal writes the same
facts in its output headers), so a map or a poses file found months later still says how it was made.
"""

from __future__ import annotations

import sys
from datetime import datetime, timezone

_command: list[str] | None = None


def set_command(argv: list[str]) -> None:
    """Called by the ``ram`` dispatcher with its arguments, so outputs record ``ram <subcommand> ...``."""
    global _command
    _command = ["ram", *argv]


def provenance() -> dict:
    """{"version": ..., "command": [argv ...], "created": ISO-8601 UTC}."""
    from . import __version__

    return {"version": __version__, "command": list(_command) if _command is not None else list(sys.argv),
            "created": datetime.now(timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")}
