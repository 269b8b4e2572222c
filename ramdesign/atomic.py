"""Atomic output: files and whole output folders appear complete or not at all.

Every command writes into a temporary sibling (same file system, so ``os.replace`` is atomic) and renames it
into place only after everything succeeded. An interrupted run (Ctrl-C, exception) leaves the old output, or
nothing, never half a file.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from .errors import UserError


def _check_writable_parent(out: Path, flag: str) -> None:
    """``out``'s folder must exist and take new files: a command creates its output, never a chain of
    missing folders somewhere a typo pointed it."""
    probe = Path(os.path.abspath(out)).parent
    if not probe.exists():
        raise UserError(f"{flag}{out}: the folder {probe} does not exist: create it first, or choose another path")
    if not probe.is_dir():
        raise UserError(f"{flag}{out}: {probe} is a file, not a folder: choose another path")
    try:
        fd, name = tempfile.mkstemp(prefix=".ram-probe-", dir=probe)
    except OSError as e:
        raise UserError(f"{flag}{out}: cannot write in {probe} ({e.strerror}): choose a writable folder") from None
    os.close(fd)
    os.unlink(name)


def check_output_dir(out: Path, *, force: bool, flag: str = "--out ") -> None:
    """Refuse an existing non-empty folder without ``force``, a file in the way, or an unwritable parent."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{flag}{out} exists and is not a folder: choose another path")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UserError(f"{flag}{out} exists and is not empty: pass --force to replace it, or choose another folder")
    _check_writable_parent(out, flag)


def check_output_file(out: Path, *, force: bool, flag: str = "--out ") -> None:
    """Refuse an existing file without ``force``, a folder in the way, or an unwritable folder."""
    out = Path(out)
    if out.is_dir():
        raise UserError(f"{flag}{out} is a folder: give a file name")
    if out.exists() and not force:
        raise UserError(f"{flag}{out} exists: pass --force to overwrite it, or choose another name")
    _check_writable_parent(out, flag)


_STAGED: dict[Path, Path] = {}      # temporary path -> final path, while a staged output is being written


def final_path(path) -> str:
    """``path`` as it will be once the staged outputs it lies in are in place: what sidecars record and
    messages print (a command run inside another's staging, as the demo runs them, must not record a
    temporary folder that is gone a moment later). Paths outside any staging come back as given."""
    p = Path(os.path.abspath(path))
    for tmp, final in _STAGED.items():
        if p == tmp or tmp in p.parents:
            out = final / p.relative_to(tmp)
            return str(out) if Path(path).is_absolute() else os.path.relpath(out)
    return str(path)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def staged_dir(out: Path) -> Iterator[Path]:
    """Yield a temporary folder beside ``out``; on success it replaces ``out`` (old content removed).

    On any exception, KeyboardInterrupt included, the temporary folder is deleted and ``out`` is untouched.
    """
    out = Path(out).resolve()
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    _STAGED[tmp] = Path(final_path(out))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    finally:
        _STAGED.pop(tmp, None)
    old = None
    if out.exists():
        old = out.parent / f".{out.name}.old-{os.getpid()}"
        os.replace(out, old)
    os.replace(tmp, out)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


@contextlib.contextmanager
def staged_file(out: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``out``; on success it is renamed onto ``out``."""
    out = Path(out).resolve()
    fd, name = tempfile.mkstemp(prefix=f".{out.name}.tmp-", dir=out.parent, suffix=out.suffix)
    os.close(fd)
    tmp = Path(name)
    os.chmod(tmp, 0o666 & ~_umask())
    try:
        yield tmp
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    os.replace(tmp, out)


def write_text(out: Path, text: str) -> None:
    """Write ``text`` to ``out`` atomically."""
    with staged_file(out) as tmp:
        tmp.write_text(text)


@contextlib.contextmanager
def staged_files(outs: list[Path]) -> Iterator[list[Path]]:
    """Like ``staged_file`` for several outputs at once: all are renamed into place only when the block
    succeeds, so an interrupted run leaves none of them half-written or out of step with the others."""
    outs = [Path(o).resolve() for o in outs]
    tmps = []
    try:
        for out in outs:
            fd, name = tempfile.mkstemp(prefix=f".{out.name}.tmp-", dir=out.parent, suffix=out.suffix)
            os.close(fd)
            os.chmod(name, 0o666 & ~_umask())
            tmps.append(Path(name))
        yield tmps
    except BaseException:
        for t in tmps:
            t.unlink(missing_ok=True)
        raise
    for t, out in zip(tmps, outs):
        os.replace(t, out)
