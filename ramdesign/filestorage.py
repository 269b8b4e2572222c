"""Reading OpenCV FileStorage YAML (map and camera files) whatever ``%YAML`` header variant they carry."""

from __future__ import annotations

import re
from pathlib import Path

from .errors import UserError


def read_text(path: Path, what: str, hint: str) -> str:
    """The text of a file the user named, or UserError '<what> <path> not found: <hint>'."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{what} {path} not found: {hint}")
    return path.read_text(errors="replace")


def open_filestorage(text: str, source: str):
    """Open YAML text with cv2.FileStorage, normalising the ``%YAML 1.x`` header variants it rejects."""
    import cv2

    body = re.sub(r"^\s*%YAML[: ]\s*1\.\d+\s*\n", "", text, count=1)
    body = "%YAML:1.0\n" + (body if body.lstrip().startswith("---") else "---\n" + body)
    try:
        fs = cv2.FileStorage(body, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except (cv2.error, SystemError) as e:   # OpenCV's parser raises SystemError on some garbage
        detail = (str(e).strip().splitlines() or ["parse error"])[-1]
        raise UserError(f"{source}: not a readable OpenCV YAML file ({detail})") from None
    if not fs.isOpened():
        raise UserError(f"{source}: not a readable OpenCV YAML file")
    return fs
