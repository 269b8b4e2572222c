"""Progress of long work, for people: a bar on a terminal, nothing in a log or a pipe.

A redirected stderr (CI logs, ``2> log.txt``, a test) would otherwise fill with carriage-return redraws,
and bad input must stay one line there; the command's own summary line says what was done.
"""

from __future__ import annotations

import sys


class Silent:
    """The stand-in where no bar is shown: takes a bar's calls and draws nothing (tqdm is not imported for
    it, 37 ms of a scripted ``ram estimate``'s 1.3 s)."""

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def bar(*, total: int | None, desc: str, unit: str = "frame", enabled: bool = True):
    """A tqdm bar on stderr when ``enabled`` and stderr is a terminal, else a ``Silent`` stand-in."""
    if not (enabled and sys.stderr.isatty()):
        return Silent()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, dynamic_ncols=True)
