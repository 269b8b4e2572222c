"""Reading frames: a video file, a folder of images (natural sort order) or a glob, as grey images.

``open_frames`` validates the input up front (exists, decodes, one resolution) so commands can fail with one
clear line before they write anything; iteration then streams frames one at a time.
"""

from __future__ import annotations

import glob as globmod
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from ramdesign.errors import UserError

IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}


def natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


@dataclass
class FrameSource:
    """Frames of one input. ``size`` is (width, height); ``count`` is exact for images, the container's
    claim for videos."""

    description: str
    size: tuple[int, int]
    count: int
    video: str | None = None
    images: list[str] | None = None

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        import cv2

        if self.video is not None:
            cap = cv2.VideoCapture(self.video)
            k = 0
            try:
                while True:
                    ok, frame = cap.read()
                    if not ok:
                        break
                    yield k, _grey(frame)
                    k += 1
            finally:
                cap.release()
        else:
            for k, path in enumerate(self.images or []):
                img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise UserError(f"{path}: not a readable image")
                if (img.shape[1], img.shape[0]) != self.size:
                    raise UserError(f"{path} is {img.shape[1]}x{img.shape[0]}, the others {self.size[0]}x"
                                    f"{self.size[1]}: give images of one camera and resolution")
                yield k, img


def _grey(frame: np.ndarray) -> np.ndarray:
    import cv2

    return frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def open_frames(spec: str | Path) -> FrameSource:
    """Open a video, an image folder or a glob; raise UserError for anything unusable."""
    import cv2

    spec = str(spec)
    p = Path(spec)
    if any(ch in spec for ch in "*?[") and not p.exists():
        files = sorted((f for f in globmod.glob(spec) if Path(f).suffix.lower() in IMAGE_EXT), key=natural_key)
        if not files:
            raise UserError(f"the pattern {spec} matches no images")
        return _image_source(files, f"{len(files)} images matching {spec}")
    if p.is_dir():
        files = sorted((str(f) for f in p.iterdir() if f.suffix.lower() in IMAGE_EXT), key=natural_key)
        if not files:
            raise UserError(f"folder {p} holds no images ({', '.join(sorted(IMAGE_EXT))})")
        return _image_source(files, f"{len(files)} images in {p}")
    if not p.exists():
        raise UserError(f"input {p} not found: give a video file, a folder of images or a glob")
    if p.suffix.lower() in IMAGE_EXT:
        return _image_source([str(p)], str(p))
    cap = cv2.VideoCapture(str(p))
    try:
        ok, frame = cap.read() if cap.isOpened() else (False, None)
        if not ok or frame is None:
            raise UserError(f"{p} is not a readable video (or it is empty or truncated before its first frame)")
        count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    finally:
        cap.release()
    return FrameSource(f"video {p}", (frame.shape[1], frame.shape[0]), max(count, 1), video=str(p))


def _image_source(files: list[str], description: str) -> FrameSource:
    import cv2

    first = cv2.imread(files[0], cv2.IMREAD_GRAYSCALE)
    if first is None:
        raise UserError(f"{files[0]}: not a readable image")
    return FrameSource(description, (first.shape[1], first.shape[0]), len(files), images=files)
