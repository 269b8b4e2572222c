"""Progress of long work, for people: a bar on a terminal, nothing in a log or a pipe.

A redirected stderr (CI logs, ``2> log.txt``, a test) would otherwise fill with carriage-return redraws,
and bad input must stay one line there; the command's own summary line says what was done.
"""

from __future__ import annotations

import sys


def bar(*, total: int | None, desc: str, unit: str = "frame", enabled: bool = True):
    """A tqdm bar on stderr when ``enabled`` and stderr is a terminal, else a silent stand-in."""
    from tqdm import tqdm

    show = enabled and sys.stderr.isatty()
    return tqdm(total=total, desc=desc, unit=unit, disable=not show, file=sys.stderr, dynamic_ncols=True)
