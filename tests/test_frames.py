"""Reading frames ahead in a thread, Motion-JPEG straight to grey, and rays undistorted on demand."""

import pickle
import threading
from pathlib import Path

import cv2
import numpy as np
import pytest

from mapper.camera import thesis_webcam
from mapper.detection.video import open_video, prefetch
from mapper.camera.rays import TILE_PX, LazyRays
from mapper.camera.rays import RayMap

DATA = Path(__file__).parent / "data"


def test_prefetch_keeps_order_and_bounds_the_lead():
    produced = []

    def items():
        for k in range(50):
            produced.append(k)
            yield k

    it = prefetch(items(), 4)
    first = next(it)
    assert first == 0
    assert len(produced) <= 1 + 4 + 1          # the one taken, a full queue, one waiting to go in
    assert [first, *it] == list(range(50))


def test_prefetch_raises_the_producers_error_where_it_happened():
    def items():
        yield 1
        yield 2
        raise ValueError("frame 3 is broken")

    it = prefetch(items(), 8)
    assert next(it) == 1 and next(it) == 2
    with pytest.raises(ValueError, match="frame 3"):
        next(it)


def test_prefetch_stops_and_closes_the_source_when_the_consumer_stops():
    closed = threading.Event()

    def items():
        try:
            k = 0
            while True:
                yield k
                k += 1
        finally:
            closed.set()

    it = prefetch(items(), 2)
    for k in it:
        if k == 3:
            break
    it.close()
    assert closed.wait(5.0)


def _mjpg_video(path: Path, n: int, rng, colour: bool) -> list[np.ndarray]:
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (320, 240))
    frames = []
    for k in range(n):
        img = cv2.GaussianBlur(rng.integers(0, 256, (240, 320, 3 if colour else 1), dtype=np.uint8), (0, 0), 3)
        img = img if colour else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR)
        cv2.putText(img, str(k), (40, 160), cv2.FONT_HERSHEY_SIMPLEX, 3, (255, 255, 255), 6)
        out.write(img)
        frames.append(img)
    out.release()
    return frames


@pytest.mark.parametrize("colour", [False, True])
def test_mjpg_frames_decode_to_grey_like_decode_then_convert(tmp_path, rng, colour):
    video = tmp_path / "clip.avi"
    written = _mjpg_video(video, 12, rng, colour)
    got = list(open_video(video))
    cap = cv2.VideoCapture(str(video))
    ref = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        ref.append(cv2.cvtColor(f, cv2.COLOR_BGR2GRAY))
    assert [k for k, _ in got] == list(range(len(ref))) and len(ref) == 12
    for (_, g), r, w in zip(got, ref, written):
        assert g.shape == r.shape and g.dtype == np.uint8
        d = np.abs(g.astype(int) - r)
        assert d.max() <= (4 if colour else 2) and d.mean() < 1.5, (d.max(), d.mean())
        # against what was written, the luma plane is unbiased (FFmpeg's colour path is about a level dark)
        bias = float(np.mean(g.astype(int) - cv2.cvtColor(w, cv2.COLOR_BGR2GRAY)))
        assert abs(bias) < 0.3, bias


def test_other_codecs_read_the_usual_way():
    src = open_video(DATA / "caliscope" / "cam_0.mp4")
    n = sum(1 for _ in src)
    cap = cv2.VideoCapture(str(DATA / "caliscope" / "cam_0.mp4"))
    m = 0
    while cap.read()[0]:
        m += 1
    assert n == m > 0


def test_lazy_rays_equal_the_full_ray_map_where_filled():
    cam = thesis_webcam()
    full = RayMap.of(cam, jacobians=False)
    lazy = LazyRays(cam)
    lazy.ensure([(100, 180, 50, 70), (-20, 10, 700, 900)])      # one box runs off the image
    filled = ~np.isnan(lazy.x)
    assert filled[50:70, 100:180].all() and filled[700:, :10].all()
    assert lazy.tiles_done == 3 * 2 + 1 * 2 and filled.sum() <= lazy.tiles_done * TILE_PX ** 2
    np.testing.assert_allclose(lazy.x[filled], full.x[filled], atol=1e-14)
    np.testing.assert_allclose(lazy.y[filled], full.y[filled], atol=1e-14)
    assert np.isnan(lazy.x[400, 640])
    back = pickle.loads(pickle.dumps(lazy))                     # to worker processes: empty, refilled there
    assert back.tiles_done == 0 and np.array_equal(back.camera.K, cam.K) and back.x.shape == lazy.x.shape
