"""Detection over a whole input: OpenCV's ArUco detector, then the edge-fit corner refinement, on all cores
(threads), streaming: frames are decoded ahead and processed a few at a time, so memory does not grow with
the video.

With ``predict`` (``ram map``), a video is cut into segments of SEGMENT_FRAMES consecutive frames, each worked
through by one thread: its first frame detected, each later one taking the markers refined in the frames
before where their corners' constant velocity puts them, checked by their codes (``codes``), and refined
from there as detected corners are. ArUco's detection was the largest cost of a mapping frame after the
refinement (6.4 of 17 ms on the 450-frame webcam orbit); a marker coming into view waits at most a segment
to be found, and a frame where the prediction loses markers is detected. Segments are cut by frame number,
so the result does not depend on the number of threads. Measured: 312 of the orbit's 450 frames predicted,
detection 2.0 ms a frame on average instead of 6.4, the map as exact (0.0083 mm both); a jerky hand-held
video (corners 20 px off their constant velocity) predicts none and is detected throughout.
"""

from __future__ import annotations

import functools
import os
from dataclasses import dataclass

import numpy as np

from ramdesign.dictionaries import MarkerDictionary

from mapper.camera import Camera
from mapper.camera.rays import undistort_pixels
from mapper.corner_information import corner_shapes, isotropic_joint, isotropic_shape, joint_of_shapes, joint_shapes
from mapper.detection import site_blur
from mapper.detection.codes import cell_samples, codes_match_px, inside_image
from mapper.detection.corners import (DETECTOR_SIGMA_PX, UNIT_SQUARE, EdgeRefiner, homographies, load_kernels,
                                      marker_points_px, say_if_compiling)
from mapper.detection.video import VideoSource

SEGMENT_FRAMES = 8           # frames a segment: the first detected, the others predicted


@dataclass(frozen=True)
class FrameDetections:
    """Markers found in one frame: ids (n,); corners (n,4,2) px, refined where ``refined`` (n,) else the
    detector's; corners_cv (n,4,2) OpenCV's own (in a predicted frame, the predicted corners); sigma_px (n,)
    each refined marker's corner standard deviation (NaN where not refined); reason (n,) why not
    (``corners.REASONS``, 0 where refined); module_px (n,) each marker's smallest module in the image;
    corner_cov (n,8,8) float32 px^2, each marker's joint corner covariance (x0 y0 ... x3 y3; zero where not
    refined), kept only when the refiner's ``keep_corner_cov`` asks for it (None otherwise); corner_shape (n,4,3)
    and corner_joint (n,36) each corner's and the four corners' joint information shapes (``corner_information``;
    None from elsewhere: isotropic)."""

    frame: int
    ids: np.ndarray
    corners: np.ndarray
    corners_cv: np.ndarray
    refined: np.ndarray
    sigma_px: np.ndarray
    reason: np.ndarray
    module_px: np.ndarray
    foreign: int = 0          # markers of the dictionary detected but left out (not in the design)
    predicted: bool = False   # the markers were taken where the frames before predicted them, not detected
    corner_cov: np.ndarray | None = None
    corner_shape: np.ndarray | None = None
    corner_joint: np.ndarray | None = None

    def usable(self, *, unrefined: bool = True, opencv: bool = False) -> tuple[np.ndarray, ...]:
        """(ids, corners (n,4,2), sigma_px (n,), shape (n,4,3), joint (n,36)) to map with: the refined markers, and
        with ``unrefined`` the others too, weighed as DETECTOR_SIGMA_PX (``mapping._detector_noise`` says why not as
        ``corners.detector_sigma_px``); ``opencv``: every marker with OpenCV's corners (the baseline). ``shape`` and
        ``joint``: each corner's and the four corners' information times sigma_px^2, the direction of their noise
        with its size taken out (``corner_information``; the identity where isotropic or not known). The arrays may
        be the detection's own: read them, do not write."""
        n = len(self.ids)
        if opencv:
            return (self.ids, self.corners_cv, np.full(n, DETECTOR_SIGMA_PX), isotropic_shape(n),
                    isotropic_joint(n))
        sigma = np.where(self.refined, self.sigma_px, DETECTOR_SIGMA_PX)
        shape = isotropic_shape(n) if self.corner_shape is None else self.corner_shape
        joint = joint_of_shapes(shape) if self.corner_joint is None else self.corner_joint
        if unrefined or self.refined.all():       # the detection's own arrays, not copies: a mapping video's
            return self.ids, self.corners, sigma, shape, joint      # frames hold them all (20 MiB at 10000 frames)
        keep = self.refined
        return self.ids[keep], self.corners[keep], sigma[keep], shape[keep], joint[keep]

    @staticmethod
    def of(frame: int, ids, corners, sigma_px: float = 0.05) -> "FrameDetections":
        """Detections from elsewhere (another detector's corners, a test's), taken as refined with the
        given noise."""
        ids = np.asarray(ids, int)
        c = np.asarray(corners, float).reshape(-1, 4, 2)
        n = len(ids)
        return FrameDetections(frame, ids, c, c, np.ones(n, bool), np.full(n, float(sigma_px)), np.zeros(n, int),
                               np.full(n, np.nan))

    @staticmethod
    def empty(frame: int) -> "FrameDetections":
        z = np.zeros((0, 4, 2))
        return FrameDetections(frame, np.zeros(0, int), z, z, np.zeros(0, bool), np.zeros(0), np.zeros(0, int),
                               np.zeros(0))


def account(dets: list[FrameDetections]) -> dict:
    """What the detections hold, for the user: markers detected, refined, left unrefined and why (with the
    module sizes of the small ones), and those left out for not being in the design."""
    from mapper.detection.corners import REASONS

    n = sum(len(d.ids) for d in dets)
    refined = sum(int(d.refined.sum()) for d in dets)
    reasons = np.concatenate([d.reason for d in dets]) if dets else np.zeros(0, int)
    mods = np.concatenate([d.module_px for d in dets]) if dets else np.zeros(0)
    out = {"detections": n, "markers": len({int(i) for d in dets for i in d.ids}), "refined": refined,
           "unrefined": {REASONS[k]: int((reasons == k).sum()) for k in REASONS if (reasons == k).any()},
           "not_in_design": sum(d.foreign for d in dets), "frames": len(dets),
           "frames_predicted": sum(d.predicted for d in dets)}
    small = np.isfinite(mods) & (reasons == 1)
    if small.any():
        out["unrefined_module_px"] = [float(mods[small].min()), float(mods[small].max())]
    return out


def describe_account(a: dict) -> str:
    """One line of ``account``."""
    parts = [f"{a['detections']} detections of {a['markers']} markers: {a['refined']} refined"]
    for why, k in a["unrefined"].items():
        extra = ""
        if why.startswith("modules") and "unrefined_module_px" in a:
            lo, hi = a["unrefined_module_px"]
            extra = f": {lo:.1f}-{hi:.1f} px"
        parts.append(f"{k} unrefined ({why}{extra})")
    if a["not_in_design"]:
        parts.append(f"{a['not_in_design']} left out (ids not in the design)")
    line = ", ".join(parts)
    if a.get("frames_predicted"):
        line += f"; {a['frames_predicted']} of {a['frames']} frames tracked by prediction"
    return line


DETECTOR_CORNERS = ("subpix", "apriltag", "contour", "none")


def make_detector(dictionary: MarkerDictionary, corners: str = "subpix"):
    """OpenCV's ArUco detector with its sub-pixel corners (``corners``: its corner refinement method, one of
    DETECTOR_CORNERS): the first guess every refinement starts from. The other methods are there for the
    baselines (APRILTAG is what a competent user of OpenCV picks for offline mapping)."""
    import cv2

    methods = {"subpix": cv2.aruco.CORNER_REFINE_SUBPIX, "apriltag": cv2.aruco.CORNER_REFINE_APRILTAG,
               "contour": cv2.aruco.CORNER_REFINE_CONTOUR, "none": cv2.aruco.CORNER_REFINE_NONE}
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = methods[corners]
    return cv2.aruco.ArucoDetector(dictionary.cv_dictionary(), params)


def _kept_cov(refiner: EdgeRefiner, corner_cov: np.ndarray) -> np.ndarray | None:
    return np.nan_to_num(corner_cov).astype(np.float32) if refiner.keep_corner_cov else None


def _information(r, keep=slice(None)) -> dict:
    """The information shapes of refinement ``r``'s markers ``keep`` (``corner_information``), made here on the
    detection threads, once a detection."""
    return {"corner_shape": corner_shapes(r.covariance[keep], r.sigma_px[keep], r.ok[keep]),
            "corner_joint": joint_shapes(r.corner_cov[keep], r.sigma_px[keep], r.ok[keep])}


def detect_one(k: int, gray: np.ndarray, det, refiner: EdgeRefiner | None, valid_ids: set[int] | None):
    corners, ids, _ = det.detectMarkers(gray)
    if ids is None:
        return FrameDetections.empty(k)
    ids = ids.ravel().astype(int)
    c = np.array([x.reshape(4, 2) for x in corners], float)
    foreign = 0
    if valid_ids is not None:
        keep = np.array([i in valid_ids for i in ids], bool)
        foreign = int((~keep).sum())
        ids, c = ids[keep], c[keep]
    if refiner is not None and len(ids):
        r = refiner.measure(gray, ids, c)
        return FrameDetections(k, ids, r.corners, c, r.ok, r.sigma_px, r.reason, r.module_px, foreign,
                               corner_cov=_kept_cov(refiner, r.corner_cov), **_information(r))
    n = len(ids)
    return FrameDetections(k, ids, c.copy(), c, np.zeros(n, bool), np.full(n, np.nan), np.zeros(n, int),
                           np.full(n, np.nan), foreign)


def predict_markers(refiner: EdgeRefiner, gray: np.ndarray, track: dict[int, list[np.ndarray]]):
    """(ids, corners (n,4,2) px) of the tracked markers whose codes show where the frames before put them:
    ``track`` holds each marker's refined corners in the last one or two frames (oldest first); each is
    tried at constant velocity, then where it last was."""
    cam = refiner.camera
    if not track:
        return np.zeros(0, int), np.zeros((0, 4, 2))
    ids = np.array(sorted(track), int)
    guesses = [np.array([2 * track[i][-1] - track[i][0] for i in ids]), np.array([track[i][-1] for i in ids])]
    samples, r, c = _code_samples(refiner.dictionary.modules)
    black = np.stack([refiner.cells(int(i))[r, c] for i in ids])
    found = np.zeros(len(ids), bool)
    out = np.zeros((len(ids), 4, 2))
    for guess in guesses:
        todo = ~found & inside_image(guess, cam.width, cam.height)
        if not todo.any():
            continue
        # the cells through each marker's homography in undistorted coordinates, then into the image
        xy = undistort_pixels(cam, guess[todo].reshape(-1, 2)).reshape(-1, 4, 2)
        uv = marker_points_px(cam, homographies(UNIT_SQUARE, xy), samples)
        good = codes_match_px(gray, uv, black[todo])
        sel = np.flatnonzero(todo)[good]
        found[sel] = True
        out[sel] = guess[sel]
    return ids[found], out[found]


@functools.lru_cache(maxsize=None)
def _code_samples(m: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``cell_samples(m)`` as homogeneous points of the unit square (S,3), and their cells' rows and columns."""
    s, t, r, c = cell_samples(m)
    return np.c_[s, t, np.ones_like(s)], r, c


def detect_segment(items, det, refiner: EdgeRefiner | None, valid_ids: set[int] | None,
                   predict: bool) -> list[FrameDetections]:
    """The frames ``items`` [(k, grey)] in order: each detected, or with ``predict`` (and a refiner) the first
    detected and each later one predicted from the frames before (``predict_markers``), detected again when
    the prediction finds fewer than two markers or loses a third of those refined in the frame before, and
    after two such frames in a row, to the segment's end."""
    out = []
    track: dict[int, list[np.ndarray]] = {}
    misses = 0
    for k, gray in items:
        fd = None
        # two misses in a row: a jerky hand-held video (corners 20 px off their constant velocity, where the code
        # check allows a quarter module): the rest of the segment is detected without trying
        attempt = predict and refiner is not None and len(track) >= 2 and misses < 2
        if attempt:
            ids, guess = predict_markers(refiner, gray, track)
            # a lost marker has usually turned away or left, but detection also finds those coming into view:
            # detecting when a third is lost keeps 1948 refined markers of the orbit's 2402 detections, 1487
            # when only a frame with fewer than two is detected (maps 0.0083 and 0.0112 mm from the truth)
            need = max(2, (2 * len(track) + 2) // 3)
            if len(ids) >= need:
                r = refiner.measure(gray, ids, guess)      # as detected corners: a guess can be a pixel off
                # markers that would not refine where predicted are left to the next detection
                keep = r.ok
                if keep.sum() >= need:
                    fd = FrameDetections(k, ids[keep], r.corners[keep], guess[keep], r.ok[keep], r.sigma_px[keep],
                                         r.reason[keep], r.module_px[keep], predicted=True,
                                         corner_cov=_kept_cov(refiner, r.corner_cov[keep]),
                                         **_information(r, keep))
        if fd is None:
            misses += attempt
            fd = detect_one(k, gray, det, refiner, valid_ids)
        else:
            misses = 0
        out.append(fd)
        track = {int(i): [*track.get(int(i), [])[-1:], c] for i, c, ok in zip(fd.ids, fd.corners, fd.refined) if ok}
    return out


def detect_all(source: VideoSource, camera: Camera, dictionary: MarkerDictionary, *, workers: int | None = None,
               valid_ids: set[int] | None = None, refine: bool = True, progress: bool = True,
               refiner: EdgeRefiner | None = None, detector_corners: str = "subpix",
               predict: bool = False) -> list[FrameDetections]:
    """Detect and refine markers in every frame of ``source``, in frame order, on ``workers`` threads
    (default: every core, at most 8); ``detector_corners``: OpenCV's corner method (``make_detector``);
    ``predict``: segments of frames tracked by prediction (module docstring; needs ``refine``). A refiner
    without a ``site_blur`` measures it from the first frames first (``site_blur.primed``).

    Threads, not processes: OpenCV's detector and the compiled refinement kernels release the GIL, so the
    threads run in parallel, while frames stay in this process's memory (no pipes to fill, no copies) and
    a Ctrl-C or an error stops everything at once, with no child process to reap or to hang on. Frames are
    decoded ahead by the source's own thread; at most a few segments per worker are in flight.
    """
    import cv2

    from ramdesign.progress import bar as progress_bar

    workers = max(1, workers or min(os.cpu_count() or 1, 8))
    if refine:
        if progress:
            say_if_compiling()
        load_kernels(camera, dictionary)       # while the first frames are read and detected
    if refine and refiner is None:
        refiner = EdgeRefiner.for_camera(camera, dictionary)
    refiner = refiner if refine else None
    predict = predict and refiner is not None
    cv2.setNumThreads(1)       # parallel over frames, not inside OpenCV: its pool would fight the workers
    bar = progress_bar(total=source.count, desc="detecting", enabled=progress)
    frames = source
    if refiner is not None:
        det0 = make_detector(dictionary, detector_corners)

        def found(gray):
            fd = detect_one(0, gray, det0, None, valid_ids)
            return fd.ids, fd.corners

        frames = site_blur.primed(refiner, source, found)
    segments = _segments(frames, SEGMENT_FRAMES if predict else 1)
    try:
        if workers == 1:
            det = make_detector(dictionary, detector_corners)
            out = []
            for seg in segments:
                out += detect_segment(seg, det, refiner, valid_ids, predict)
                bar.update(len(seg))
            return out
        return _detect_threaded(segments, dictionary, refiner, valid_ids, workers, bar, detector_corners, predict)
    finally:
        bar.close()


def _segments(source, n: int):
    """The source's (k, grey) frames in lists of n consecutive frames (the last may be shorter)."""
    seg = []
    for item in source:
        seg.append(item)
        if len(seg) == n:
            yield seg
            seg = []
    if seg:
        yield seg


def _detect_threaded(segments, dictionary, refiner, valid_ids, workers: int, bar, detector_corners: str,
                     predict: bool) -> list[FrameDetections]:
    """``detect_all`` on worker threads fed segments from a bounded queue; results put back in frame order."""
    import queue
    import threading

    todo: queue.Queue = queue.Queue(maxsize=workers)      # bounded: memory does not grow with the video
    done: queue.Queue = queue.Queue()
    stop = threading.Event()

    def work():
        det = make_detector(dictionary, detector_corners)
        while not stop.is_set():
            try:
                item = todo.get(timeout=0.05)
            except queue.Empty:
                continue
            if item is None:
                return
            try:
                done.put(detect_segment(item, det, refiner, valid_ids, predict))
            except BaseException as e:           # handed to the main thread, raised there
                done.put(e)
                stop.set()
                return

    threads = [threading.Thread(target=work, name=f"detect-{i}", daemon=True) for i in range(workers)]
    for th in threads:
        th.start()
    results: dict[int, FrameDetections] = {}

    def collect(timeout: float | None):
        """Move finished segments into ``results``; wait up to ``timeout`` s for the first (None: do not wait)."""
        while True:
            try:
                r = done.get(timeout=timeout) if timeout else done.get_nowait()
            except queue.Empty:
                return
            if isinstance(r, BaseException):
                raise r
            for fd in r:
                results[fd.frame] = fd
            bar.update(len(r))
            timeout = None

    def put(item) -> None:
        while not stop.is_set():
            try:
                todo.put(item, timeout=0.05)
                return
            except queue.Full:
                collect(None)

    try:
        for seg in segments:
            put(seg)
            collect(None)
        for _ in threads:
            put(None)
        while any(th.is_alive() for th in threads):
            collect(0.05)
        collect(None)
    finally:
        stop.set()                   # on an error or Ctrl-C the workers finish their segment and leave
        for th in threads:
            th.join(timeout=5.0)
    return [results[k] for k in sorted(results)]
