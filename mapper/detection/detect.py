"""Detection over a whole input: OpenCV's ArUco detector, then the edge-fit corner refinement, on all cores
(threads), streaming: frames are decoded ahead and processed a few at a time, so memory does not grow with
the video.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ramdesign.dictionaries import MarkerDictionary

from mapper.camera import Camera
from mapper.detection.corners import EdgeRefiner
from mapper.detection.video import VideoSource


@dataclass(frozen=True)
class FrameDetections:
    """Markers found in one frame: ids (n,), refined corners (n,4,2) px, OpenCV's own corners (n,4,2),
    and whether the refinement succeeded (n,)."""

    frame: int
    ids: np.ndarray
    corners: np.ndarray
    corners_cv: np.ndarray
    refined: np.ndarray

    def usable(self, *, refined_only: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """(ids, corners) to map with: refined corners (or OpenCV's, for the baseline)."""
        if refined_only:
            return self.ids[self.refined], self.corners[self.refined]
        return self.ids, self.corners_cv


def make_detector(dictionary: MarkerDictionary):
    """OpenCV's ArUco detector with sub-pixel corners: the first guess every refinement starts from."""
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(dictionary.cv_dictionary(), params)


def detect_one(k: int, gray: np.ndarray, det, refiner: EdgeRefiner | None, valid_ids: set[int] | None):
    corners, ids, _ = det.detectMarkers(gray)
    if ids is None:
        z = np.zeros((0, 4, 2))
        return FrameDetections(k, np.zeros(0, int), z, z, np.zeros(0, bool))
    ids = ids.ravel().astype(int)
    c = np.array([x.reshape(4, 2) for x in corners], float)
    if valid_ids is not None:
        keep = np.array([i in valid_ids for i in ids])
        ids, c = ids[keep], c[keep]
    if refiner is not None and len(ids):
        refined, ok = refiner.refine(gray, ids, c)
    else:
        refined, ok = c.copy(), np.zeros(len(ids), bool)
    return FrameDetections(k, ids, refined, c, ok)


def detect_all(source: VideoSource, camera: Camera, dictionary: MarkerDictionary, *, workers: int | None = None,
               valid_ids: set[int] | None = None, refine: bool = True, progress: bool = True,
               refiner: EdgeRefiner | None = None) -> list[FrameDetections]:
    """Detect and refine markers in every frame of ``source``, in frame order, on ``workers`` threads
    (default: every core, at most 8).

    Threads, not processes: OpenCV's detector and the compiled refinement kernels release the GIL, so the
    threads run in parallel, while frames stay in this process's memory (no pipes to fill, no copies) and
    a Ctrl-C or an error stops everything at once, with no child process to reap or to hang on. Frames are
    decoded ahead by the source's own thread; at most a few frames per worker are in flight.
    """
    import cv2

    from ramdesign.progress import bar as progress_bar

    workers = max(1, workers or min(os.cpu_count() or 1, 8))
    if refine and refiner is None:
        refiner = EdgeRefiner.for_camera(camera, dictionary)
    refiner = refiner if refine else None
    cv2.setNumThreads(1)       # parallel over frames, not inside OpenCV: its pool would fight the workers
    bar = progress_bar(total=source.count, desc="detecting", enabled=progress)
    try:
        if workers == 1:
            det = make_detector(dictionary)
            out = []
            for k, g in source:
                out.append(detect_one(k, g, det, refiner, valid_ids))
                bar.update(1)
            return out
        return _detect_threaded(source, dictionary, refiner, valid_ids, workers, bar)
    finally:
        bar.close()


def _detect_threaded(source, dictionary, refiner, valid_ids, workers: int, bar) -> list[FrameDetections]:
    """``detect_all`` on worker threads fed from a bounded queue; results put back in frame order."""
    import queue
    import threading

    todo: queue.Queue = queue.Queue(maxsize=2 * workers)      # bounded: memory does not grow with the video
    done: queue.Queue = queue.Queue()
    stop = threading.Event()

    def work():
        det = make_detector(dictionary)
        while not stop.is_set():
            try:
                item = todo.get(timeout=0.05)
            except queue.Empty:
                continue
            if item is None:
                return
            try:
                done.put(detect_one(*item, det, refiner, valid_ids))
            except BaseException as e:           # handed to the main thread, raised there
                done.put(e)
                stop.set()
                return

    threads = [threading.Thread(target=work, name=f"detect-{i}", daemon=True) for i in range(workers)]
    for th in threads:
        th.start()
    results: dict[int, FrameDetections] = {}

    def collect(timeout: float | None):
        """Move finished frames into ``results``; wait up to ``timeout`` s for the first (None: do not wait)."""
        while True:
            try:
                r = done.get(timeout=timeout) if timeout else done.get_nowait()
            except queue.Empty:
                return
            if isinstance(r, BaseException):
                raise r
            results[r.frame] = r
            bar.update(1)
            timeout = None

    def put(item) -> None:
        while not stop.is_set():
            try:
                todo.put(item, timeout=0.05)
                return
            except queue.Full:
                collect(None)

    try:
        for item in source:
            put(item)
            collect(None)
        for _ in threads:
            put(None)
        while any(th.is_alive() for th in threads):
            collect(0.05)
        collect(None)
    finally:
        stop.set()                   # on an error or Ctrl-C the workers finish their frame and leave
        for th in threads:
            th.join(timeout=5.0)
    return [results[k] for k in sorted(results)]
