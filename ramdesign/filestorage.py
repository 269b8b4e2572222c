"""OpenCV FileStorage YAML (map, camera, board and hand-eye files): reading whatever ``%YAML`` header variant a
file carries, and writing with the ``%YAML:1.0`` header that ArUco and MarkerMapper (OpenCV 3/4) need."""

from __future__ import annotations

import re
from .errors import UserError


def open_filestorage(text: str, source: str, expected: str = "an OpenCV YAML file"):
    """Open YAML text with cv2.FileStorage, normalising the ``%YAML 1.x`` header variants it rejects; UserError
    naming ``source`` and what it should have been (``expected``) if it does not parse."""
    import cv2

    body = re.sub(r"^\s*%YAML[: ]\s*1\.\d+\s*\n", "", text, count=1)
    body = "%YAML:1.0\n" + (body if body.lstrip().startswith("---") else "---\n" + body)
    try:
        fs = cv2.FileStorage(body, cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY)
    except cv2.error as e:
        detail = (str(e).strip().splitlines() or ["parse error"])[-1]
        raise UserError(f"{source} does not parse as YAML ({detail}): give {expected}") from None
    except SystemError:                      # OpenCV's Python binding on some garbage: no useful detail
        raise UserError(f"{source} does not parse as YAML: give {expected}") from None
    if not fs.isOpened():
        raise UserError(f"{source} does not parse as YAML: give {expected}")
    return fs


def filestorage_text(items: dict) -> str:
    """YAML text of ``items`` (name -> number, string or array) as OpenCV writes it, under the ``%YAML:1.0``
    header: ArUco and MarkerMapper (OpenCV 3/4) want the old header; OpenCV 5 reads both."""
    import cv2

    fs = cv2.FileStorage("out.yml", cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_MEMORY)
    for k, v in items.items():
        fs.write(k, v)
    return re.sub(r"^%YAML[: ]1\.\d", "%YAML:1.0", fs.releaseAndGetString(), count=1)
