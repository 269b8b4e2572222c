"""The corner refiner on rendered frames with exact corners, through camera processing: unbiased under tone
curves, demosaicing, sharpening and compression, where fitting only the outer edges is not."""

from pathlib import Path

import numpy as np
import pytest

from mapper.camera import thesis_webcam
from mapper.detection import site_blur as sb
from mapper.detection.corners import EdgeRefiner
from mapper.detection.detect import detect_one, make_detector
from mapper.sim.camera_processing import PROFILES, CameraProcessing, ToneCurve
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel
from ramdesign.config import DesignConfig

CHI2_2D_2SIGMA = 6.18      # chi^2 with 2 degrees of freedom at the 2-sigma level, 95.45 %
GAMMA_22 = CameraProcessing("gamma 2.2", ToneCurve("power", gamma=2.2))


def _perimeter(c):
    return np.sum(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1))


def _score(processing: CameraProcessing, *, tone_invariant: bool = True, frames: int = 10, min_module_px=0.0,
           site_blur: list | None = None, max_pixels_per_edge: int | None = None, d2: list | None = None):
    """(RMS corner error px, mean perimeter ratio - 1 in ppm, share refined, mean reported sigma px) over
    ``frames`` frames of the orbit of an as-built default target, counting refined markers whose modules are
    at least ``min_module_px``. Given a list ``site_blur``, the pixel sites' blur is measured first from the
    orbit's first frames, as the commands do, and appended to it; ``max_pixels_per_edge``: the refiner's
    (default: its own); a list ``d2`` gets each counted corner's squared Mahalanobis distance from the truth
    under its reported covariance."""
    cfg = DesignConfig().validate()
    model = TargetModel.from_map(cfg, cfg.design_map()).as_built(np.random.default_rng(7), offset_rms_mm=0.8,
                                                                 turn_rms_deg=0.8)
    cam = thesis_webcam()
    sim = Simulator(model, cam, SimConfig(frames=450, seed=4))
    sim.processing = processing
    ref = EdgeRefiner.for_camera(cam, cfg.dict_info, sim.rays, tone_invariant=tone_invariant)
    if max_pixels_per_edge is not None:
        ref.max_pixels_per_edge = max_pixels_per_edge
    det = make_detector(cfg.dict_info)
    if site_blur is not None:
        def found(img):
            fd = detect_one(0, img, det, None, None)
            return fd.ids, fd.corners

        sb.primed(ref, ((k, sim.frame(k)[0]) for k in range(sb.SAMPLE_FRAMES)), found)
        site_blur.append(ref.site_blur)
    errors, ratios, sigmas, n, n_ok = [], [], [], 0, 0
    for k in np.linspace(0, 449, frames).astype(int):
        img, truth = sim.frame(int(k))
        c, ids, _ = det.detectMarkers(img)
        if ids is None:
            continue
        keep = [i for i, m in enumerate(ids.ravel()) if str(m) in truth["corners_px"]]
        ids = ids.ravel()[keep]
        c = np.array([c[i].reshape(4, 2) for i in keep], float)
        r = ref.measure(img, ids, c)
        for i, mid in enumerate(ids):
            true = np.array(truth["corners_px"][str(mid)])
            n += 1
            if r.ok[i] and r.module_px[i] >= min_module_px:
                n_ok += 1
                err = r.corners[i] - true
                errors.append(err)
                ratios.append(_perimeter(r.corners[i]) / _perimeter(true) - 1)
                sigmas.append(r.sigma_px[i])
                if d2 is not None:
                    d2.extend(np.einsum("ki,kij,kj->k", err, np.linalg.inv(r.covariance[i]), err))
    e = np.linalg.norm(np.concatenate(errors), axis=1)
    return float(np.sqrt(np.mean(e ** 2))), float(np.mean(ratios) * 1e6), n_ok / n, float(np.mean(sigmas))


@pytest.mark.parametrize("processing", [GAMMA_22, PROFILES["webcam"], PROFILES["phone"]], ids=lambda p: p.name)
def test_corners_are_unbiased_through_camera_processing(processing):
    """With the pixel sites' blur measured first from the video, as the commands do. The reported covariance
    neither too wide nor too narrow where a camera mosaics and sharpens (the correlated noise the refiner's
    floor stands for): median squared Mahalanobis distance 1.0-1.1 on these scenes (a 2D Gaussian's 1.39; the
    errors' tails are heavier), 0.58-0.67 with the 0.015 px floor of before. A tone curve alone has none of
    that noise, and the floor covers it widely (0.51)."""
    d2 = []
    rms, ppm, refined, sigma = _score(processing, site_blur=[], d2=d2)
    assert abs(ppm) < 100, ppm
    assert rms < 0.07, rms
    assert refined > 0.75, refined
    assert 0.005 < sigma < 0.1, sigma
    median, within = float(np.median(d2)), float(np.mean(np.array(d2) < CHI2_2D_2SIGMA))
    assert (0.8 if processing.bayer else 0.3) < median < 2.0 and within > 0.9, (median, within)


def test_linear_sensor_corners():
    """Markers of 4 px modules and more; smaller ones are refined at their own (larger) sigma."""
    rms, ppm, refined, _ = _score(PROFILES["linear"], min_module_px=4.0)
    assert rms < 0.04 and abs(ppm) < 60 and refined > 0.7, (rms, ppm, refined)


@pytest.mark.slow
def test_a_frames_big_markers_use_more_of_their_edges_pixels():
    """Each frame's corners fit up to MAX_PIXELS_PER_EDGE pixels an edge, ram map's MAPPING_PIXELS_PER_EDGE: on
    markers of 8 px modules and more the larger cap brings the corners closer, the same markers refined (these
    six frames: 0.027 -> 0.022 px; the benchmark's 450, 0.029 -> 0.018 px)."""
    from mapper.detection.corners import MAPPING_PIXELS_PER_EDGE, MAX_PIXELS_PER_EDGE

    assert MAX_PIXELS_PER_EDGE >= 4 * MAPPING_PIXELS_PER_EDGE
    few = _score(PROFILES["webcam"], frames=6, min_module_px=8.0, max_pixels_per_edge=MAPPING_PIXELS_PER_EDGE)
    many = _score(PROFILES["webcam"], frames=6, min_module_px=8.0)
    assert abs(many[2] - few[2]) < 0.02 and many[0] < 0.9 * few[0], (few, many)


def test_outer_edges_alone_shrink_through_a_tone_curve():
    """Why the inner edges are fitted too: the outer border edge alone moves towards black."""
    rms, ppm, _, _ = _score(GAMMA_22, tone_invariant=False, frames=6)
    assert ppm < -2000 and rms > 0.2, (ppm, rms)


BAYER_BILINEAR = CameraProcessing("bayer", bayer=True, demosaic="bilinear")


@pytest.mark.slow
def test_pixel_site_blur_is_measured_and_taken_off_the_corners():
    """Bilinear demosaicing blurs the four sites of the mosaic differently (by about 0.3 px^2 between
    the most and least blurred); measured from a video's first frames, modelling it takes about an eighth
    off the corners' error over these 8 frames (0.033 -> 0.029 px; a fifth and more while the simulator
    blurred whole pixels, which exaggerated the sites' differences). A grey sensor's sites measure alike and its corners do not change."""
    rms0, ppm0, _, _ = _score(BAYER_BILINEAR, frames=8)
    measured = []
    rms1, ppm1, _, _ = _score(BAYER_BILINEAR, frames=8, site_blur=measured)
    est = measured[0]
    spread = sb.spread_px2(est.var_px2)
    assert est.edges >= 100 and spread > 2 * sb.MIN_SPREAD_PX2, (est.edges, est.var_px2)
    assert rms1 < 0.93 * rms0 and abs(ppm1) < 100, (rms0, rms1, ppm1)
    lin0, _, _, _ = _score(PROFILES["linear"], frames=8)
    lin1, _, _, _ = _score(PROFILES["linear"], frames=8, site_blur=measured)
    assert np.abs(measured[1].var_px2).max() < 0.03, measured[1].var_px2
    assert abs(lin1 - lin0) < 0.05 * lin0, (lin0, lin1)


def _against_the_board(source: Path, board_spec: tuple, invert: bool) -> tuple[int, int, float, float]:
    """A real video or photo set of a ChArUco board, refined as the commands do (the camera's sharpening and
    pixel sites' blur measured from the first frames first) from OpenCV SUBPIX's corners: (markers OpenCV
    finds, markers refined, RMS px of the refined corners from the board's saddle points' prediction, RMS
    px of OpenCV's corners of the same markers from it), over the frames showing 12 board markers or more."""
    import cv2

    from mapper.calibration.board import BoardConfig
    from mapper.calibration.calibrate import calibrate_views, detect_views, predicted_marker_corners
    from mapper.detection.video import open_video

    board = BoardConfig(*board_spec).validate()
    src = open_video(source)
    views = {v.frame: v for v in detect_views(src, board, invert=invert, progress=False)[0]}
    cam = calibrate_views(list(views.values()), board, src.size).camera
    ref = EdgeRefiner.for_camera(cam, board.dict_info)
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(board.dict_info.cv_dictionary(), p)
    frames = [(k, 255 - g if invert else g) for k, g in src if k in views and len(views[k].ids) >= 12]

    def found(gray):
        c, ids, _ = det.detectMarkers(gray)
        return ids.ravel(), np.array([x.reshape(4, 2) for x in c], float)

    n, ours, opencv = 0, [], []
    for k, gray in sb.primed(ref, frames, found):
        predicted = predicted_marker_corners(views[k], board, cam)
        ids, c = found(gray)
        keep = [j for j, i in enumerate(ids) if int(i) in predicted]
        ids, c = ids[keep], c[keep]
        r = ref.measure(gray, ids, c)
        n += len(ids)
        for j, i in enumerate(ids):
            if r.ok[j]:
                ours.append(r.corners[j] - predicted[int(i)])
                opencv.append(c[j] - predicted[int(i)])
    rms = [float(np.sqrt(np.mean(np.sum(np.concatenate(e) ** 2, axis=1)))) for e in (ours, opencv)]
    return n, len(ours), rms[0], rms[1]


def test_a_real_webcams_small_markers_are_refined_and_lie_nearer_the_board_than_opencvs():
    """caliscope's cam 2 (a real 720p webcam, H.264, markers of 3-5 px modules): at least 85 % of the markers
    OpenCV finds are refined (256 of 280, bench_real.py; 64 % when an outer edge whose contrast its fit could
    not tell, 80 +- 60 against the others' 75 +- 2, refused the marker), and the refined corners lie nearer
    the board's saddle points' prediction than OpenCV's corners of the same markers (0.31 px RMS against
    SUBPIX 0.96, APRILTAG 0.74)."""
    data = Path(__file__).parent / "data" / "caliscope"
    n, refined, ours, opencv = _against_the_board(data / "cam_2.mp4", (4, 5, 54.0, 40.5, "DICT_4X4_1000"),
                                                  True)
    assert n > 200
    assert refined >= 0.85 * n, (refined, n)
    assert ours < 0.4 and ours < 0.5 * opencv, (ours, opencv)


def test_the_tutorial_photos_tiny_markers_refined_only_where_they_settle():
    """OpenCV's ChArUco tutorial photos (3-4 px modules): the refined corners lie within 0.5 px RMS of the
    board's prediction, nearer than OpenCV's of the same markers (0.42 against 0.80 px on 34 of 68 markers,
    bench_real.py). 0.56 px on 37 markers while a marker whose last pass still moved its corners by more
    than a detector's noise was kept whenever its own noise allowed the move (grazing and tiny markers
    reporting 0.2-0.35 px moved 1-2 px off); 0.49 px on 27 while an inner edge whose fit failed still counted
    as its side's and left that side's bias free."""
    data = Path(__file__).parent / "data" / "opencv_aruco_calibration"
    n, refined, ours, opencv = _against_the_board(data, (5, 7, 40.0, 20.0, "DICT_6X6_250"), False)
    assert n >= 60 and refined >= 30, (n, refined)
    assert ours < 0.5 and ours < 0.6 * opencv, (ours, opencv)


@pytest.mark.slow
def test_the_detectors_noise_model_fits_the_corners_the_refiner_leaves_out():
    """``corners.detector_sigma_px`` was measured on the benchmark's orbits; on another scene (this orbit of
    an as-built target through the webcam's processing) each unrefined marker's corner errors over its modelled
    variance have a median near 1, where DETECTOR_SIGMA_PX alone would be several times too small."""
    from mapper.detection.corners import DETECTOR_SIGMA_PX, detector_sigma_px

    cfg = DesignConfig().validate()
    model = TargetModel.from_map(cfg, cfg.design_map()).as_built(np.random.default_rng(7), offset_rms_mm=0.8,
                                                                 turn_rms_deg=0.8)
    cam = thesis_webcam()
    sim = Simulator(model, cam, SimConfig(frames=450, seed=4))
    sim.processing = PROFILES["webcam"]
    ref, det = EdgeRefiner.for_camera(cam, cfg.dict_info, sim.rays), make_detector(cfg.dict_info)
    z2, z2_const = [], []
    for k in range(0, 450, 15):
        img, truth = sim.frame(k)
        fd = detect_one(k, img, det, ref, None)
        out = ~fd.refined
        s = detector_sigma_px(fd.corners[out])
        for i, c, si in zip(fd.ids[out], fd.corners[out], s):
            e = c - np.array(truth["corners_px"][str(int(i))])
            z2.append(np.mean(e ** 2) / si ** 2)
            z2_const.append(np.mean(e ** 2) / DETECTOR_SIGMA_PX ** 2)
    assert len(z2) >= 10, len(z2)
    assert 0.3 < np.median(z2) < 3.0 and np.median(z2_const) > 2.0 * np.median(z2), (np.median(z2), np.median(z2_const))
    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    np.testing.assert_allclose(detector_sigma_px(np.array([square * 90, square * [90, 9]])), [0.45, 2.5])


def test_foreshortening_is_the_homographys_module_sizes(rng):
    """``corners.foreshortening`` (a closed form, vectorised) against the singular values of the Jacobian, at
    the centre, of the homography solved by a direct linear transform."""
    from mapper.detection.corners import foreshortening

    square = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    quads = square * rng.uniform(20, 200, (300, 1, 1)) + rng.normal(0, 1, (300, 4, 2)) * rng.uniform(0, 30, (300, 1, 1))
    want = []
    for q in quads:
        A = []
        for (u, v), (x, y) in zip(square, q):
            A += [[u, v, 1, 0, 0, 0, -x * u, -x * v, -x], [0, 0, 0, u, v, 1, -y * u, -y * v, -y]]
        H = np.linalg.svd(np.array(A))[2][-1].reshape(3, 3)
        p = H @ [0.5, 0.5, 1.0]
        J = (H[:2, :2] - np.outer(p[:2] / p[2], H[2, :2])) / p[2]
        s = np.linalg.svd(J, compute_uv=False)
        want.append(s[1] / s[0])
    np.testing.assert_allclose(foreshortening(quads), want, rtol=1e-8)
    assert foreshortening(square[None] * 50)[0] == pytest.approx(1.0)
