"""Reading video: a video file, a folder of images (natural sort order), a glob or a live camera, as grey images.

``open_video`` validates the input up front (exists, decodes, one resolution) so commands can fail with one
clear line before they write anything; iteration then streams frames one at a time, decoded ahead in a
background thread (OpenCV's decoders release the GIL, so decoding overlaps the caller's work on the other
core). Motion-JPEG videos, what webcams record, are decoded straight to grey from their JPEG packets:
libjpeg then decodes only the luma plane, with no colour conversion (4.2 ms instead of 6.0 ms a 720p frame).
The levels agree with decode-then-convert to a level or two; against the frames that were written, the luma
plane is unbiased while FFmpeg's colour path comes out about one level dark (tests/test_frames.py).
"""

from __future__ import annotations

import glob as globmod
import queue
import re
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, TypeVar

import numpy as np

from ramdesign.errors import UserError

T = TypeVar("T")
# frames decoded ahead, at most (26 frames of 720p grey, 3 of 4K): decoding (3 ms a 720p frame) outruns
# detection (7 ms a frame on 2 cores) and tracking (2.8 ms), so the queue only absorbs jitter, and ram map's
# workers hold segments of frames of their own. At 256 MiB it filled up: ram map peaked at 483 MiB; 48 MiB:
# 337 MiB, 24 MiB: 299 MiB at the same speed (/usr/bin/time, 450-frame orbit)
PREFETCH_BYTES = 24 * 2**20
IMAGE_EXT = {".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp"}


def natural_key(name: str):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", name)]


@dataclass
class VideoSource:
    """Frames of one input. ``size`` is (width, height); ``count`` is exact for images, the container's
    claim for videos."""

    description: str
    size: tuple[int, int]
    count: int
    video: str | None = None
    images: list[str] | None = None
    decoded: int = 0          # frames the last full pass decoded

    def check_complete(self) -> str | None:
        """After a full pass: None if the video held the frames it declares, else a warning to print; a
        UserError if it ended before half of them (a damaged file: the result would mislead). Containers'
        counts can be a frame or two off, so shortfalls of up to 2 frames or 1 % pass."""
        if self.video is None or self.decoded >= self.count - max(2, self.count // 100):
            return None
        what = f"{self.video} ends after {self.decoded} of the {self.count} frames it declares (truncated or damaged?)"
        if self.decoded < self.count / 2:
            raise UserError(f"{what}: copy it again, or cut it to its readable part "
                            f"(ffmpeg -i {Path(self.video).name} -c copy fixed.avi)")
        return f"warning: {what}; the result uses those {self.decoded}"

    def __iter__(self) -> Iterator[tuple[int, np.ndarray]]:
        depth = max(2, min(512, PREFETCH_BYTES // max(self.size[0] * self.size[1], 1)))
        return prefetch(self.frames(), depth)

    def frames(self) -> Iterator[tuple[int, np.ndarray]]:
        """The frames in order, decoded in the calling thread."""
        import cv2

        self.decoded = 0
        if self.video is not None:
            for item in _video_frames(self.video):
                self.decoded += 1
                yield item
        else:
            for k, path in enumerate(self.images or []):
                img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
                if img is None:
                    raise UserError(f"{path}: not a readable image")
                if (img.shape[1], img.shape[0]) != self.size:
                    raise UserError(f"{path} is {img.shape[1]}x{img.shape[0]}, the others {self.size[0]}x"
                                    f"{self.size[1]}: give images of one camera and resolution")
                yield k, img


def _video_frames(path: str) -> Iterator[tuple[int, np.ndarray]]:
    """Grey frames of a video; Motion-JPEG packets decoded to grey directly when OpenCV's FFmpeg backend
    hands them out, else decoded and converted."""
    import cv2

    k = 0
    cap = cv2.VideoCapture(path)
    try:
        fourcc = int(cap.get(cv2.CAP_PROP_FOURCC)).to_bytes(4, "little").decode("latin-1").upper()
        if fourcc == "MJPG" and cap.getBackendName() == "FFMPEG" and cap.set(cv2.CAP_PROP_FORMAT, -1):
            while True:
                ok, packet = cap.read()
                if not ok:
                    return
                img = cv2.imdecode(packet, cv2.IMREAD_GRAYSCALE) if packet.ndim == 2 and packet.shape[0] == 1 \
                    else None
                if img is None:
                    break       # not a plain JPEG packet (no Huffman tables, say): decode the usual way from here
                yield k, img
                k += 1
            cap.release()
            cap = cv2.VideoCapture(path)
            for _ in range(k):
                cap.grab()
        while True:
            ok, frame = cap.read()
            if not ok:
                return
            yield k, _grey(frame)
            k += 1
    finally:
        cap.release()


class prefetch(Iterator[T]):
    """``items`` produced in a background thread, at most ``depth`` ahead of the consumer, in order.

    The thread starts at once, so frames are decoded while the caller is still setting up (importing the
    compiled kernels, say). An exception in the producer is raised in the consumer where it happened; when
    the consumer stops early (break, error, Ctrl-C) or drops the iterator, the producer is told to stop and
    its generator is closed.
    """

    def __init__(self, items: Iterable[T], depth: int):
        self._q: queue.Queue = queue.Queue(maxsize=depth)
        self._stop = threading.Event()
        self._done = False
        self._worker = threading.Thread(target=self._produce, args=(items,), name="frame-prefetch", daemon=True)
        self._worker.start()

    def _put(self, entry) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(entry, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def _produce(self, items):
        it = iter(items)
        try:
            for item in it:
                if not self._put((0, item)):
                    return
            self._put((1, None))
        except BaseException as e:        # handed over to the consumer, raised there
            self._put((2, e))
        finally:
            close = getattr(it, "close", None)
            if close is not None:
                close()

    def __iter__(self) -> "prefetch[T]":
        return self

    def __next__(self) -> T:
        if self._done:
            raise StopIteration
        kind, value = self._q.get()
        if kind == 0:
            return value
        self.close()
        if kind == 1:
            raise StopIteration
        raise value

    def close(self) -> None:
        self._done = True
        self._stop.set()
        if self._worker.is_alive() and self._worker is not threading.current_thread():
            self._worker.join(timeout=5.0)

    def __del__(self):
        self.close()


def _grey(frame: np.ndarray) -> np.ndarray:
    import cv2

    return frame if frame.ndim == 2 else cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)


def open_video(spec: str | Path) -> VideoSource:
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
    return VideoSource(f"video {p}", (frame.shape[1], frame.shape[0]), max(count, 1), video=str(p))


def _image_source(files: list[str], description: str) -> VideoSource:
    import cv2

    first = cv2.imread(files[0], cv2.IMREAD_GRAYSCALE)
    if first is None:
        raise UserError(f"{files[0]}: not a readable image")
    return VideoSource(description, (first.shape[1], first.shape[0]), len(files), images=files)


class LiveSource:
    """A camera by index or device path; frames until it stops (or the command is interrupted: ``ram estimate
    --out -`` streams its rows as they come, ``--max-frames`` ends a recording)."""

    def __init__(self, spec: str):
        import cv2

        self.cap = cv2.VideoCapture(int(spec) if spec.isdigit() else spec)
        if not self.cap.isOpened():
            raise UserError(f"cannot open camera {spec}: check the device index or path")
        ok, frame = self.cap.read()
        if not ok:
            raise UserError(f"camera {spec} gives no frames")
        self.first = frame
        self.size = (frame.shape[1], frame.shape[0])
        self.count = 0
        self.description = f"camera {spec}"

    def __iter__(self):
        import cv2

        frame, k = self.first, 0
        try:
            while frame is not None:
                yield k, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
                k += 1
                ok, frame = self.cap.read()
                if not ok:
                    break
        finally:
            self.cap.release()        # the device is free again however the run ends


def open_input(spec: str):
    """A live camera (an index such as ``0``, or ``/dev/videoN``) or else ``open_video(spec)``."""
    if spec.isdigit() or spec.startswith("/dev/video"):
        return LiveSource(spec)
    return open_video(spec)
