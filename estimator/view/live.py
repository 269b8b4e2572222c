"""``ram view --live``: track a camera (or play a video at its frame rate) and move the target on the page.

A video file is paced to its own frame rate so the page shows what a camera at that rate would; a camera
is read as fast as it delivers. Tracking runs on the command's main thread, so Ctrl-C stops it between
frames and the camera is released by ``LiveSource`` however the stream ends.
"""

from __future__ import annotations

import sys
import threading
import time
from pathlib import Path

from ramdesign.markermap import MarkerMap


def stream(viewer, input_spec: str, map_path: Path, camera, camera_path: Path, *, loop: bool = False,
           stop: threading.Event | None = None, quiet: bool = False) -> int:
    """Track ``input_spec`` with ``camera`` (loaded from ``camera_path``) and update ``viewer`` per frame;
    returns the frames shown."""
    import cv2

    from mapper.detection.video import LiveSource, VideoSource, open_input

    from estimator.tracker import Tracker

    mm = MarkerMap.load(Path(map_path))
    source = open_input(str(input_spec))
    camera.check_image_size(source.size, camera_file=camera_path, input_name=f"{input_spec}")
    fps_file = None
    if isinstance(source, VideoSource) and source.video:
        cap = cv2.VideoCapture(source.video)
        fps_file = cap.get(cv2.CAP_PROP_FPS) or 30.0
        cap.release()
    cv2.setNumThreads(1)
    shown = 0
    while True:
        tracker = Tracker(mm, camera)
        t0 = time.perf_counter()
        last = t0
        frames = iter(source)
        try:
            for j, (k, gray) in enumerate(frames):
                if stop is not None and stop.is_set():
                    return shown
                res = tracker.track(k, gray)
                now = time.perf_counter()
                rate = fps_file if fps_file else 1.0 / max(now - last, 1e-6)
                last = now
                viewer.live_update(k, res.pose, len(res.ids), rate)
                shown += 1
                if fps_file:                                     # play a file at its own rate
                    wait = t0 + (j + 1) / fps_file - time.perf_counter()
                    if wait > 0:
                        time.sleep(wait)
        finally:
            getattr(frames, "close", lambda: None)()
        if not loop or isinstance(source, LiveSource):
            break
        source = open_input(str(input_spec))
    if not quiet:
        print(f"ram view: the stream ended after {shown} frames; the page stays up (Ctrl-C to stop)",
              file=sys.stderr, flush=True)
    return shown
