"""Reading the files a user names: whatever is wrong with one (missing, a folder, not text, not the expected
kind) becomes one ``UserError`` naming the file and what it should be."""

from __future__ import annotations

import json
from pathlib import Path

from .errors import UserError


def read_text(path: Path, what: str, hint: str) -> str:
    """The text of a file the user named, or UserError '<what> <path> not found: <hint>' (or not text)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} {path} not found: {hint}")
    data = path.read_bytes()
    if b"\0" in data[:4096]:
        raise UserError(f"{path} is a binary file, not a {what}: {hint}")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise UserError(f"{path} is not a text file, not a {what}: {hint}") from None


def read_json(path: Path, what: str, hint: str) -> dict:
    """A JSON object from a file the user named, or UserError naming the file."""
    text = read_text(path, what, hint)
    try:
        obj = json.loads(text)
    except ValueError:
        raise UserError(f"{path} is not JSON, not a {what}: {hint}") from None
    if not isinstance(obj, dict):
        raise UserError(f"{path} holds no JSON object, not a {what}: {hint}")
    return obj
