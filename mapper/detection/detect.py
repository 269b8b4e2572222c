"""Detection over a whole input: OpenCV's ArUco detector, then the edge-fit corner refinement, spread over
the cores, streaming (frames go to the workers in small batches, so memory does not grow with the video).
"""

from __future__ import annotations

import contextlib

import os
import sys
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


_WORKER: dict = {}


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


def _init_worker(dictionary, refiner, valid):
    import cv2

    cv2.setNumThreads(1)
    _WORKER.update(det=make_detector(dictionary), refiner=refiner, valid=valid)


def _work(batch):
    det, refiner, valid = _WORKER["det"], _WORKER["refiner"], _WORKER["valid"]
    return [detect_one(k, g, det, refiner, valid) for k, g in batch]


@contextlib.contextmanager
def _sigint_deferred():
    """Block SIGINT in this thread for the duration (POSIX); a Ctrl-C meanwhile is delivered on leaving."""
    import signal

    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def detect_all(source: VideoSource, camera: Camera, dictionary: MarkerDictionary, *, workers: int | None = None,
               valid_ids: set[int] | None = None, refine: bool = True, progress: bool = True,
               refiner: EdgeRefiner | None = None, start_method: str = "forkserver") -> list[FrameDetections]:
    """Detect and refine markers in every frame of ``source``, in frame order.

    start_method: how worker processes start. "forkserver" is safe anywhere; "fork" saves about two
    seconds but only where this process has not yet run OpenCV's parallel code (a forked child inherits
    its thread pool half-alive and can hang in it), as in a fresh ``ram map``.
    """
    import multiprocessing as mp

    import cv2
    from tqdm import tqdm

    workers = workers or min(os.cpu_count() or 1, 8)
    if refine and refiner is None:
        refiner = EdgeRefiner.for_camera(camera, dictionary)
    refiner = refiner if refine else None
    out: list[FrameDetections] = []
    bar = tqdm(total=source.count, desc="detecting", unit="frame", disable=not progress, file=sys.stderr)
    batch_size = 8
    try:
        if workers <= 1:
            cv2.setNumThreads(1)
            det = make_detector(dictionary)
            for k, g in source:
                out.append(detect_one(k, g, det, refiner, valid_ids))
                bar.update(1)
        else:
            ctx = mp.get_context(start_method)
            if start_method == "forkserver":
                ctx.set_forkserver_preload(["mapper.detection.detect"])
            with _sigint_deferred():
                # a Ctrl-C during the fork would be swallowed by the fork hooks (logging's, say): hold it until
                # the workers exist, then it interrupts as usual
                pool = ctx.Pool(workers, initializer=_init_worker, initargs=(dictionary, refiner, valid_ids))
            with pool:
                pending = []
                batch = []
                for item in source:
                    batch.append(item)
                    if len(batch) == batch_size:
                        pending.append(pool.apply_async(_work, (batch,)))
                        batch = []
                    while len(pending) > 2 * workers:        # bounded: memory does not grow with the video
                        res = pending.pop(0).get()
                        out.extend(res)
                        bar.update(len(res))
                if batch:
                    pending.append(pool.apply_async(_work, (batch,)))
                for p in pending:
                    res = p.get()
                    out.extend(res)
                    bar.update(len(res))
    finally:
        bar.close()
    return out
