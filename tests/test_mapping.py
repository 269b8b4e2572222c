"""The mapper end to end: synthetic video with exact truth, real detections (TagSLAM), bad input."""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mapper.camera import Camera, thesis_webcam
from mapper.detection.detect import FrameDetections
from mapper.solve.mapping import MapperConfig, build_map
from ramdesign.errors import UserError
from ramdesign.geometry import marker_corners_local
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import R_from_quat

pytestmark = pytest.mark.slow   # builds CAD, renders video or PDFs

RAM = [sys.executable, "-m", "estimator.main"]
DATA = Path(__file__).parent / "data"


def _align_rms_mm(mm: MarkerMap, truth: dict[int, np.ndarray]):
    from mapper.sim.scoring import map_errors

    e = map_errors(mm, truth)
    return e["rms_mm"], e["scale_ppm"], e["errors_m"]


@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    """A short as-built orbit video (80 frames, thesis webcam) and its truth, made with `ram simulate`."""
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import write_design_without_cad

    root = tmp_path_factory.mktemp("mapsim")
    write_design_without_cad(DesignConfig().validate(), root)
    res = subprocess.run([*RAM, "simulate", "--design", str(root / "design.yml"), "--frames", "80", "--seed", "7",
                          "--out", str(root / "sim"), "--quiet"], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    return root


def test_map_command_meets_the_accuracy_goal(simulated, tmp_path):
    out = tmp_path / "map.yml"
    sim = simulated / "sim"
    res = subprocess.run([*RAM, "map", str(sim / "video.avi"), "--camera", str(sim / "camera.yml"),
                          "--design", str(simulated / "design.yml"), "--report", str(tmp_path / "report"),
                          "--out", str(out)], capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr
    # not on a terminal: no progress bar, no solver chatter; what was detected, the pixel sites' blur measured,
    # the intrinsics, what was written
    lines = res.stderr.splitlines()
    assert len(lines) == 5 and "refined" in lines[0] and lines[1].startswith("sharpening: an unsharp mask") \
        and lines[2].startswith("pixel sites' blur") and lines[3].startswith("intrinsics ") \
        and lines[4].startswith("wrote "), res.stderr
    mm = MarkerMap.load(out)
    truth = {int(k): np.array(v) for k, v in json.loads((sim / "truth.json").read_text())["markers"].items()}
    assert mm.ids == sorted(truth)
    rms_mm, scale_ppm, E = _align_rms_mm(mm, truth)
    assert rms_mm < 0.03, rms_mm
    assert abs(scale_ppm) < 150, scale_ppm
    # --design: the map is already in the RAM frame, so it matches the truth without any alignment
    direct = np.vstack([mm.corners_m[i] - truth[i] for i in mm.ids])
    assert np.sqrt(np.mean(np.sum(direct ** 2, axis=1))) * 1000 < 0.5
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["frames_used"] > 40 and side["frame"].startswith("RAM")
    # the simulated webcam sharpens (0.6 at 1 px): found, and put into the edge model
    assert side["sharpening"]["modelled"] and side["sharpening"]["edge_residual_gain"] > 0.01, side["sharpening"]
    assert side["timings_s"]["report_s"] > 0 and (tmp_path / "report" / "report.pdf").exists()
    # an orbit in 80 frames turns 4.5 degrees a frame: too fast to predict, every frame is detected
    assert 0 <= side["detections"]["frames_predicted"] <= 80 * 7 // 8
    from ramdesign.transforms import rigid_fit, transform_points

    design = MarkerMap.load(simulated / "design.yml")
    # the map is aligned to the design by all its corners: so must the truth be, to compare deviations
    T_design_truth = rigid_fit(np.vstack([truth[i] for i in mm.ids]), design.all_corners_m())
    for k, m in side["markers"].items():
        assert m["observations"] > 0 and m["corner_sigma_mm"] > 0
        # the reported as-built deviation is the true one (the aligned truth's centre off the design's)
        true_dev_mm = (transform_points(T_design_truth, truth[int(k)]).mean(axis=0)
                       - design.corners_m[int(k)].mean(axis=0)) * 1000
        assert np.linalg.norm(np.array(m["as_built_deviation"]["offset_xyz_mm"]) - true_dev_mm) < 0.1, k
    # reported 2-sigma (Mahalanobis, 3D) covers most true corner errors
    d2 = []
    for k, i in enumerate(mm.ids):
        cov = np.array(side["markers"][str(i)]["corner_covariance_mm2"])
        for c in range(4):
            e = E[4 * k + c] * 1000
            d2.append(e @ np.linalg.pinv(cov[c]) @ e)
    assert np.mean(np.array(d2) < 8.02) > 0.7
    for name in ("map3d.png", "residuals.png", "covisibility.png", "report.pdf"):
        assert (tmp_path / "report" / name).stat().st_size > 0
    # readable by plain OpenCV FileStorage, as the ArUco library reads it
    import cv2

    fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
    assert fs.getNode("aruco_bc_markers").size() == 13


def test_refine_intrinsics_writes_a_camera_close_to_the_truth(simulated, tmp_path):
    sim = simulated / "sim"
    out = tmp_path / "map.yml"
    res = subprocess.run([*RAM, "map", str(sim / "video.avi"), "--camera", str(sim / "camera.yml"), "--marker-mm",
                          "88", "--refine-intrinsics", "--out", str(out), "--quiet"], capture_output=True, text=True,
                         timeout=600)
    assert res.returncode == 0, res.stderr
    refined = Camera.load(tmp_path / "map_camera.yml")
    truth = Camera.load(sim / "camera.yml")
    assert abs(refined.K[0, 0] / truth.K[0, 0] - 1) < 0.005
    assert abs(refined.K[0, 2] - truth.K[0, 2]) < 3.0
    assert json.loads(out.with_suffix(".json").read_text())["camera_refined"] is not None


def test_refined_corners_and_their_map_through_the_python_api(simulated):
    from mapper.detection.detect import detect_all
    from mapper.detection.video import open_video
    from ramdesign.dictionaries import resolve_dictionary

    sim = simulated / "sim"
    cam = Camera.load(sim / "camera.yml")
    truth = json.loads((sim / "truth.json").read_text())
    dets = detect_all(open_video(sim / "video.avi"), cam, resolve_dictionary("ARUCO_MIP_36h12"), progress=False)
    errs, per, small, sig = [], [], [], []
    for d, f in zip(dets, truth["frames"]):
        for i, mid in enumerate(d.ids):
            t = f["corners_px"].get(str(mid))
            if t is None or not d.refined[i]:
                continue
            t = np.array(t)
            errs.append(d.corners[i] - t)
            small.append(d.module_px[i] < 4.0)
            sig.append(d.sigma_px[i])
            per.append(np.sum(np.linalg.norm(d.corners[i] - np.roll(d.corners[i], -1, 0), axis=1))
                       / np.sum(np.linalg.norm(t - np.roll(t, -1, 0), axis=1)) - 1)
    e = np.linalg.norm(np.stack(errs), axis=2)              # (markers, 4) through the default webcam processing
    small, per, w = np.array(small), np.array(per), 1.0 / np.array(sig) ** 2
    assert len(errs) > 200
    assert np.sqrt(np.mean(e[~small] ** 2)) < 0.06, np.sqrt(np.mean(e[~small] ** 2))
    assert np.sqrt(np.mean(e ** 2)) < 0.09, np.sqrt(np.mean(e ** 2))    # modules of 2.5-4 px included
    # no scale bias from modules of 4 px up; the smaller ones (biased inwards) count by their noise, as in the map
    assert abs(np.mean(per[~small])) < 100e-6, np.mean(per[~small])
    assert abs(np.sum(w * per) / np.sum(w)) < 100e-6, np.sum(w * per) / np.sum(w)
    ours = build_map(dets, cam, MapperConfig(marker_m=0.088)).marker_map("ARUCO_MIP_36h12", 0.088)
    t = {int(k): np.array(v) for k, v in truth["markers"].items()}
    rms_mm, scale_ppm, _ = _align_rms_mm(ours, t)
    assert rms_mm < 0.03 and abs(scale_ppm) < 150, (rms_mm, scale_ppm)


def test_real_tagslam_detections_agree_with_the_reference():
    """Real recorded AprilTag detections (TagSLAM test 16): our map matches TagSLAM's tag poses."""
    d = json.loads((DATA / "tagslam_test_16" / "decoded_test_16.json").read_text())
    K = np.array([[1506.9, 0, 641.176], [0, 1506.28, 524.495], [0, 0, 1]])
    cam = Camera(1280, 1024, K, np.array([-0.233024, 0.217972, 0.000104351, -9.65731e-05, -0.0913426]))
    dets = []
    for k, fr in enumerate(d["detections"]):
        ids = np.array([t["id"] for t in fr["tags"]])
        # TagSLAM's corner order is (-s,-s), (s,-s), (s,s), (-s,s): reversed, it is TL TR BR BL
        c = np.array([np.array(t["corners"])[[3, 2, 1, 0]] for t in fr["tags"]])
        dets.append(FrameDetections.of(k, ids, c))
    res = build_map(dets, cam, MapperConfig(marker_m=0.16, dedupe_px=0.0))
    mm = res.marker_map("TAG36h11", 0.16)
    ref = {}
    for i in range(5):
        tf = d["reference_tf_last"][f"lab->tag_{i}"]
        q = tf["q_xyzw"]
        R = R_from_quat([q[3], q[0], q[1], q[2]])
        ref[i] = marker_corners_local(0.16) @ R.T + np.array(tf["t"])
    rms_mm, scale_ppm, _ = _align_rms_mm(mm, ref)
    assert rms_mm < 0.05, rms_mm
    assert res.sigma_px < 0.2 and not res.rejected


@pytest.fixture(scope="module")
def slow_orbit(tmp_path_factory):
    """The first 48 frames of a 450-frame orbit (0.8 degrees a frame, as the benchmark's), webcam processing,
    as an image folder, with their truth."""
    import cv2

    from mapper.sim.simulate import SimConfig, Simulator
    from mapper.sim.target import TargetModel
    from ramdesign.config import DesignConfig

    root = tmp_path_factory.mktemp("slow")
    cfg = DesignConfig().validate()
    cam = thesis_webcam()
    sim = Simulator(TargetModel.from_map(cfg, cfg.design_map()), cam, SimConfig(frames=450, seed=11))
    truth = []
    for k in range(48):
        img, t = sim.frame(k)
        cv2.imwrite(str(root / f"f{k:03d}.png"), img)
        truth.append(t)
    cam.save(root / "camera.yml")
    return root, cam, truth


def test_tracked_segments_match_detection_and_do_not_depend_on_threads(slow_orbit):
    """ram map's tracking by prediction: the same corners with one thread or two, corners as exact as where
    every frame is detected (both against the truth and each other), most refined markers kept."""
    from mapper.detection.detect import SEGMENT_FRAMES, account, detect_all
    from mapper.detection.video import open_video
    from ramdesign.dictionaries import resolve_dictionary

    root, cam, truth = slow_orbit
    d = resolve_dictionary("ARUCO_MIP_36h12")
    runs = {(p, w): detect_all(open_video(root), cam, d, progress=False, predict=p, workers=w)
            for p, w in ((True, 1), (True, 2), (False, 2))}
    for a, b in zip(runs[True, 1], runs[True, 2]):
        assert np.array_equal(a.ids, b.ids) and np.array_equal(a.corners, b.corners)
    assert account(runs[True, 2])["frames_predicted"] >= 48 // 2
    err = {True: [], False: []}
    apart, kept, total = [], 0, 0
    for k, (p, q) in enumerate(zip(runs[True, 2], runs[False, 2])):
        cp = {int(i): c for i, c, ok in zip(p.ids, p.corners, p.refined) if ok}
        cq = {int(i): c for i, c, ok in zip(q.ids, q.corners, q.refined) if ok}
        total += len(cq)
        kept += len(cp.keys() & cq.keys())
        for i in (cp.keys() & cq.keys()) if p.predicted else ():
            t = np.array(truth[k]["corners_px"][str(i)])
            err[True].append(cp[i] - t)
            err[False].append(cq[i] - t)
            apart.append(cp[i] - cq[i])
    rms = {p: float(np.sqrt(np.mean(np.sum(np.square(e), axis=-1)))) for p, e in err.items()}
    # markers coming into view wait for the next detection, a segment at most (the orbit's 450 frames: 91 %)
    assert total > 100 and kept >= 0.85 * total, (kept, total)
    assert rms[True] < 1.1 * rms[False] + 0.002, rms
    # the two starts settle within their noise of each other (a pass stops once it moves under 0.15 px)
    assert np.median(np.linalg.norm(np.array(apart), axis=-1)) < 0.03
    assert SEGMENT_FRAMES > 1


def test_a_prediction_off_by_half_a_module_fails_the_code_check(slow_orbit):
    from mapper.detection.corners import EdgeRefiner
    from mapper.detection.detect import detect_one, make_detector, predict_markers
    from ramdesign.dictionaries import resolve_dictionary

    import cv2

    root, cam, _ = slow_orbit
    d = resolve_dictionary("ARUCO_MIP_36h12")
    ref = EdgeRefiner.for_camera(cam, d)
    gray = cv2.imread(str(root / "f000.png"), cv2.IMREAD_GRAYSCALE)
    fd = detect_one(0, gray, make_detector(d), ref, None)
    track = {int(i): [c] for i, c, ok in zip(fd.ids, fd.corners, fd.refined) if ok}
    assert len(track) >= 3
    ids, guess = predict_markers(ref, gray, track)
    assert set(ids.tolist()) == set(track)
    for i, (c,) in track.items():
        half = 0.5 * (c[1] - c[0]) / d.modules            # half a module along the top edge
        ids, _ = predict_markers(ref, gray, {i: [c + half]})
        assert len(ids) == 0, i


def test_disconnected_graph_names_the_pieces():
    cam = thesis_webcam()
    from mapper.sim.simulate import SimConfig, Simulator
    from mapper.sim.target import TargetModel
    from ramdesign.config import DesignConfig

    cfg = DesignConfig().validate()
    sim = Simulator(TargetModel.from_map(cfg, cfg.design_map()), cam, SimConfig(frames=10))
    dets = []
    for k in range(10):
        _, truth = sim.frame(k)
        ids = np.array(sorted(int(i) for i in truth["corners_px"]))
        c = np.array([truth["corners_px"][str(i)] for i in ids])
        # pretend two groups are never seen together: keep only {0,1} in even frames, {5,6,...} in odd
        keep = np.isin(ids, [0, 1, 2, 3, 4]) if k % 2 == 0 else ~np.isin(ids, [0, 1, 2, 3, 4])
        dets.append(FrameDetections.of(k, ids[keep], c[keep]))
    with pytest.raises(UserError, match=r"separate groups.*\|"):
        build_map(dets, cam, MapperConfig(marker_m=0.088))


def _truth_detections(frames: int, seed: int = 0):
    """(camera, the simulator's exact corners of ``frames`` orbit frames as refined detections)."""
    from mapper.sim.simulate import SimConfig, Simulator
    from mapper.sim.target import TargetModel
    from ramdesign.config import DesignConfig

    cam = thesis_webcam()
    cfg = DesignConfig().validate()
    sim = Simulator(TargetModel.from_map(cfg, cfg.design_map()), cam, SimConfig(frames=frames, seed=seed))
    rng = np.random.default_rng(seed)
    dets = []
    for k in range(frames):
        truth = sim._visible_corners(sim.trajectory.T_cam_ram[k])        # no image needed
        ids = np.array(sorted(truth))
        c = np.array([truth[i] for i in ids]) + rng.normal(0.0, 0.03, (len(ids), 4, 2))
        dets.append(FrameDetections.of(k, ids, c, sigma_px=0.03))
    return cam, dets


def test_a_marker_whose_every_observation_is_rejected_leaves_the_map():
    """It keeps the initial map's pose and the covariance of no data (it was written so, 4 mm off where it
    reported 0.004 mm): out of the map, and said so."""
    import dataclasses

    cam, dets = _truth_detections(24)
    seen = [int(i) for d in dets for i in d.ids]
    bad = max(set(seen), key=lambda m: (0 < seen.count(m) <= 6, -m))
    rng = np.random.default_rng(1)
    for j, d in enumerate(dets):
        hit = d.ids == bad
        if hit.any():       # a different misdetection in each frame: nothing places it consistently
            c = d.corners.copy()
            c[hit] += rng.normal(0.0, 25.0, (hit.sum(), 4, 2))
            dets[j] = dataclasses.replace(d, corners=c, corners_cv=c)
    res = build_map(dets, cam, MapperConfig(marker_m=0.088, intrinsics="fixed"))
    assert res.left_out == {bad: seen.count(bad)} and bad not in res.poses and bad not in res.corner_cov_m2
    assert set(res.poses) == set(seen) - {bad} and bad not in res.marker_obs


def test_a_marker_never_refined_reports_its_detectors_noise(monkeypatch):
    """A marker whose every observation is a detector's corners has a covariance scaled from the weight they were
    solved with (DETECTOR_SIGMA_PX) to their noise (``corners.detector_sigma_px``, by how foreshortened each
    view is); the map is the same."""
    import dataclasses

    from mapper.detection.corners import DETECTOR_SIGMA_PX, detector_sigma_px
    from mapper.solve import mapping

    cam, dets = _truth_detections(24)
    seen = [int(i) for d in dets for i in d.ids]
    lone = max(set(seen), key=lambda m: (seen.count(m) >= 4, -seen.count(m), m))
    dets = [dataclasses.replace(d, refined=d.refined & (d.ids != lone)) for d in dets]
    cfg = MapperConfig(marker_m=0.088, intrinsics="fixed")
    scaled = build_map(dets, cam, cfg)
    monkeypatch.setattr(mapping, "detector_sigma_px", lambda c: np.full(len(c), DETECTOR_SIGMA_PX))
    plain = build_map(dets, cam, cfg)
    others = [n for m, n in scaled.marker_refined_obs.items() if m != lone]
    assert scaled.marker_refined_obs[lone] == 0 and min(others) > 0
    views = np.array([d.corners[d.ids == lone][0] for d in dets if lone in d.ids])
    ratio = float(np.mean((detector_sigma_px(views) / DETECTOR_SIGMA_PX) ** 2))
    assert ratio > 2.0
    for m in plain.poses:
        np.testing.assert_array_equal(plain.poses[m], scaled.poses[m])
        np.testing.assert_allclose(scaled.corner_cov_m2[m], (ratio if m == lone else 1.0) * plain.corner_cov_m2[m],
                                   rtol=1e-9)
    # no marker refined at all (--no-refine): the residuals' variance, which scales the covariance, is the
    # detector's corners' own already, so nothing is scaled again
    none = [dataclasses.replace(d, refined=np.zeros(len(d.ids), bool)) for d in dets]
    plain_none = build_map(none, cam, cfg)
    monkeypatch.undo()
    for m, c in build_map(none, cam, cfg).corner_cov_m2.items():
        np.testing.assert_array_equal(c, plain_none.corner_cov_m2[m])


def test_no_frame_with_two_markers_is_an_error():
    cam = thesis_webcam()
    c = marker_corners_local(1.0)[:, :2] * 50 + 300
    dets = [FrameDetections.of(k, np.array([3]), c[None]) for k in range(5)]
    with pytest.raises(UserError, match="two markers"):
        build_map(dets, cam, MapperConfig(marker_m=0.088))


def _run_map(*args):
    return subprocess.run([*RAM, "map", *map(str, args)], capture_output=True, text=True, timeout=300)


def test_bad_input(simulated, tmp_path):
    sim = simulated / "sim"
    out = tmp_path / "map.yml"
    cases = [
        ([tmp_path / "missing.avi", "--camera", sim / "camera.yml", "--marker-mm", 88], "not found"),
        ([simulated / "design.json", "--camera", sim / "camera.yml", "--marker-mm", 88], "not a readable video"),
        ([sim / "video.avi", "--camera", sim / "camera.yml", "--marker-mm", 0], "positive"),
        ([sim / "video.avi", "--camera", sim / "camera.yml", "--marker-mm", 88, "--dictionary", "NOPE"],
         "unknown dictionary"),
        ([sim / "video.avi", "--camera", sim / "camera.yml"], "--marker-mm is required"),
    ]
    small = tmp_path / "small.yml"
    thesis_webcam().scaled(0.5).save(small)
    cases.append(([sim / "video.avi", "--camera", small, "--marker-mm", 88], "1280x720"))
    nan_cam = tmp_path / "nan.yml"
    import cv2

    fs = cv2.FileStorage(str(nan_cam), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 1280)
    fs.write("image_height", 720)
    fs.write("camera_matrix", np.array([[np.nan, 0, 640], [0, 1000, 360], [0, 0, 1.0]]))
    fs.write("distortion_coefficients", np.zeros((1, 5)))
    fs.release()
    cases.append(([sim / "video.avi", "--camera", nan_cam, "--marker-mm", 88], "NaN"))
    trunc = tmp_path / "trunc.avi"
    trunc.write_bytes((sim / "video.avi").read_bytes()[:2000])
    cases.append(([trunc, "--camera", sim / "camera.yml", "--marker-mm", 88], "not a readable video"))
    blank = tmp_path / "blank"
    blank.mkdir()
    import cv2

    for k in range(3):
        cv2.imwrite(str(blank / f"f{k}.png"), np.full((720, 1280), 128, np.uint8))
    cases.append(([blank, "--camera", sim / "camera.yml", "--marker-mm", 88], "two markers"))
    for args, needle in cases:
        res = _run_map(*args, "--out", out)
        assert res.returncode == 2, (args, res.stderr)
        last = res.stderr.strip().splitlines()[-1]
        assert needle in last and "Traceback" not in res.stderr, (needle, res.stderr)
        assert not out.exists() and not out.with_suffix(".json").exists()


def test_interrupted_map_leaves_nothing(simulated, tmp_path):
    """Ctrl-C at a terminal while the frames are being detected: exit 130, nothing written, nothing left."""
    import signal

    from terminal import OnTerminal

    sim = simulated / "sim"
    out = tmp_path / "map.yml"
    run = OnTerminal([*RAM, "map", str(sim / "video.avi"), "--camera", str(sim / "camera.yml"),
                      "--marker-mm", "88", "--out", str(out)])
    assert run.wait_for(r"detecting:.*\b([1-9]\d*)/\d+"), run.text      # the bar draws on a terminal
    run.proc.send_signal(signal.SIGINT)
    assert run.finish() == 130, run.text
    assert not out.exists() and "Traceback" not in run.text and "interrupted" in run.text
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_real_photos_of_small_markers_map_and_match_the_printed_board(tmp_path):
    """OpenCV's ChArUco tutorial photos: 17 markers of ~3 px modules per photo, refused before for being
    small. They map, most with the refiner's corners, and the map matches the board's printed geometry."""
    from mapper.calibration.board import BoardConfig
    from mapper.sim.scoring import map_errors

    photos = DATA / "opencv_aruco_calibration"
    out = tmp_path / "map.yml"
    res = subprocess.run([*RAM, "map", str(photos), "--camera", str(photos / "tutorial_camera_charuco.yml"),
                          "--marker-mm", "20", "--dictionary", "DICT_6X6_250", "--out", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert "unrefined (modules under" in res.stderr          # the account says what was used how
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["detections"]["markers"] == 17 and side["detections"]["refined"] >= 5
    board = {i: c for i, c in BoardConfig(5, 7, 40.0, 20.0, "DICT_6X6_250").markers()}
    e = map_errors(MarkerMap.load(out), board)
    assert e["markers"] == 17 and e["rms_mm"] < 1.5 and abs(e["scale_ppm"]) < 5000, (e["rms_mm"], e["scale_ppm"])


def test_a_real_webcams_video_of_a_flat_print_maps_to_its_layout(tmp_path):
    """caliscope's cam 0 (a real 720p webcam, 48 frames of a flat ChArUco print, white markers on black):
    ram calibrate, then ram map of its frames inverted. The map matches the printed layout to 0.105 mm RMS
    once its scale is taken out (a print's own scale is not known) and its scale is +752 ppm (the inverted
    print's ink spread and what the refiner leaves); with the camera calibrated in-process, OpenCV's corners
    through the same bundle adjustment: SUBPIX 0.46 mm and +14400 ppm, APRILTAG 0.12 mm and +1570 ppm, ours
    0.095 mm and +676 ppm (bench_real.py)."""
    import cv2

    from mapper.calibration.board import BoardConfig
    from mapper.detection.video import open_video
    from mapper.sim.scoring import map_errors

    video = DATA / "caliscope" / "cam_0.mp4"
    cam = tmp_path / "cam.yml"
    res = subprocess.run([*RAM, "calibrate", str(video), "--squares", "4x5", "--square-mm", "54", "--marker-mm",
                          "40.5", "--dictionary", "DICT_4X4_1000", "--invert", "--out", str(cam), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    (tmp_path / "frames").mkdir()
    for k, gray in open_video(video):
        cv2.imwrite(str(tmp_path / "frames" / f"{k:03d}.png"), 255 - gray)
    out = tmp_path / "map.yml"
    res = subprocess.run([*RAM, "map", str(tmp_path / "frames"), "--camera", str(cam), "--marker-mm", "40.5",
                          "--dictionary", "DICT_4X4_1000", "--out", str(out), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    det = json.loads(out.with_suffix(".json").read_text())["detections"]
    assert det["refined"] >= 0.9 * det["detections"]
    e = map_errors(MarkerMap.load(out), dict(BoardConfig(4, 5, 54.0, 40.5, "DICT_4X4_1000").markers()))
    assert e["markers"] == 10 and e["shape_rms_mm"] < 0.15 and abs(e["scale_ppm"]) < 1500, e


def test_detect_writes_every_frames_corners(tmp_path):
    photos = DATA / "opencv_aruco_calibration"
    out = tmp_path / "det.json"
    res = subprocess.run([*RAM, "detect", str(photos), "--camera", str(photos / "tutorial_camera_charuco.yml"),
                          "--dictionary", "DICT_6X6_250", "--out", str(out)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    doc = json.loads(out.read_text())
    assert doc["units"] == "px" and doc["dictionary"] == "DICT_6X6_250" and len(doc["frames"]) == 4
    assert doc["provenance"]["command"][:2] == ["ram", "detect"]
    # the photos' markers, 3 px a module, give too few edges to measure a mask: none is modelled, and it says so
    assert not doc["sharpening"]["modelled"] and doc["sharpening"]["edges"] < 40
    m = doc["frames"][1]["markers"]
    assert len(m) >= 15
    for v in m.values():
        c = np.array(v["corners_px"])
        assert c.shape == (4, 2) and isinstance(v["refined"], bool)
        # a refined marker's own sigma; the others the detector's noise model (corners.detector_sigma_px)
        assert 0 < v["sigma_px"] < 1.0 if v["refined"] else 0.3 <= v["sigma_px"] <= 2.5, v
        # TL TR BR BL: clockwise on screen (image y down), a positive shoelace area
        area = 0.5 * np.sum(c[:, 0] * np.roll(c[:, 1], -1) - np.roll(c[:, 0], -1) * c[:, 1])
        assert area > 0
        if v["refined"]:
            # the joint covariance of the eight coordinates: symmetric, positive definite, and its diagonal
            # what sigma_px summarises (the mean corner variance per axis)
            C = np.array(v["covariance_px2"])
            assert C.shape == (8, 8) and np.allclose(C, C.T, rtol=1e-3, atol=1e-9)
            assert np.linalg.eigvalsh(C).min() > 0
            assert np.sqrt(np.mean(np.diag(C))) == pytest.approx(v["sigma_px"], rel=0.02)
        else:
            assert "covariance_px2" not in v
    assert any(v["refined"] for f in doc["frames"] for v in f["markers"].values())


def test_intrinsics_are_refined_when_held_out_frames_confirm_it(simulated, tmp_path):
    """--intrinsics auto (the default): a camera file 1 % off in focal length is refined, and the map is
    right; the true camera is kept as calibrated."""
    sim = simulated / "sim"
    cam = Camera.load(sim / "camera.yml")
    K = cam.K.copy()
    K[0, 0] *= 1.01
    K[1, 1] *= 1.01
    Camera(cam.width, cam.height, K, cam.dist).save(tmp_path / "off.yml")
    truth = {int(k): np.array(v) for k, v in json.loads((sim / "truth.json").read_text())["markers"].items()}
    for camfile, expect in ((tmp_path / "off.yml", True), (sim / "camera.yml", False)):
        out = tmp_path / f"map_{expect}.yml"
        res = _run_map(sim / "video.avi", "--camera", camfile, "--marker-mm", 88, "--out", out)
        assert res.returncode == 0, res.stderr
        side = json.loads(out.with_suffix(".json").read_text())
        assert side["intrinsics"]["refined"] is expect, side["intrinsics"]
        assert out.with_name(out.stem + "_camera.yml").exists() is expect
        rms_mm, scale_ppm, _ = _align_rms_mm(MarkerMap.load(out), truth)
        assert rms_mm < 0.03 and abs(scale_ppm) < 150, (camfile, rms_mm, scale_ppm)
    refined = Camera.load(tmp_path / "map_True_camera.yml")
    assert abs(refined.K[0, 0] / cam.K[0, 0] - 1) < 0.002


def test_a_nearly_planar_scene_keeps_the_calibration():
    """TagSLAM's five tags in a line say nothing about the focal length: auto keeps the camera."""
    d = json.loads((DATA / "tagslam_test_16" / "decoded_test_16.json").read_text())
    K = np.array([[1506.9, 0, 641.176], [0, 1506.28, 524.495], [0, 0, 1]])
    cam = Camera(1280, 1024, K, np.array([-0.233024, 0.217972, 0.000104351, -9.65731e-05, -0.0913426]))
    dets = [FrameDetections.of(k, [t["id"] for t in fr["tags"]],
                               [np.array(t["corners"])[[3, 2, 1, 0]] for t in fr["tags"]])
            for k, fr in enumerate(d["detections"])]
    res = build_map(dets, cam, MapperConfig(marker_m=0.16, dedupe_px=0.0))
    assert res.intrinsics.mode == "auto" and not res.intrinsics.refine and res.intrinsics.frames_test > 50
    np.testing.assert_array_equal(res.camera.K, cam.K)
    # the map kept is the one solved beside the test, on its own thread: the same as solving it alone
    alone = build_map(dets, cam, MapperConfig(marker_m=0.16, dedupe_px=0.0, intrinsics="fixed"))
    assert alone.intrinsics.frames_test == 0 and sorted(alone.poses) == sorted(res.poses)
    for m in res.poses:
        np.testing.assert_array_equal(res.poses[m], alone.poses[m])


@pytest.mark.parametrize("keep", [0.2, 0.85])
def test_a_truncated_video_is_named_an_error_or_a_warning(simulated, tmp_path, keep):
    """A video cut short: under half its declared frames is an error (exit 2, nothing written), more is a
    warning; FFmpeg's own complaints do not reach the console."""
    sim = simulated / "sim"
    data = (sim / "video.avi").read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[:int(len(data) * keep)])
    out = tmp_path / "map.yml"
    res = _run_map(str(cut), "--camera", str(sim / "camera.yml"), "--marker-mm", "88", "--out", str(out))
    assert "[mjpeg" not in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert "cut.avi ends after" in res.stderr and "of the 80 frames it declares" in res.stderr, res.stderr
    if keep < 0.5:
        assert res.returncode == 2 and not out.exists(), res.stderr
        assert len(res.stderr.strip().splitlines()) == 1
    else:
        assert res.returncode == 0 and out.exists() and "warning:" in res.stderr, res.stderr


def test_a_marker_size_that_disagrees_with_the_design_is_a_warning(simulated, tmp_path):
    sim = simulated / "sim"
    out = tmp_path / "map.yml"
    res = _run_map(str(sim / "video.avi"), "--camera", str(sim / "camera.yml"), "--design",
                   str(simulated / "design.yml"), "--marker-mm", "45", "--out", str(out))
    assert res.returncode == 0, res.stderr
    assert "warning: the map is 0.51" in res.stderr and "--marker-mm (45 mm)" in res.stderr, res.stderr
    assert abs(json.loads(out.with_suffix(".json").read_text())["against_design"]["scale"] - 45 / 88) < 0.01


def test_the_initial_map_of_a_long_video_keeps_every_marker_pair(rng):
    from mapper.solve.mapping import initial_frames

    frames = [(k, rng.choice(20, size=int(rng.integers(2, 5)), replace=False), None, None) for k in range(3000)]
    frames[1234] = (1234, np.array([40, 41]), None, None)            # the only view of this pair
    kept = initial_frames(frames, most=500)
    pairs = lambda fs: {(min(a, b), max(a, b)) for f in fs for a in f[1] for b in f[1] if a != b}   # noqa: E731
    assert 500 <= len(kept) < 3000 and pairs(kept) == pairs(frames)
    assert [f[0] for f in kept] == sorted(f[0] for f in kept)
    assert initial_frames(frames[:400], most=500) == frames[:400]


def test_the_spanning_forest_is_scipys(rng):
    """``pose_graph.spanning_forest`` (written to keep scipy's import out of ``ram map``) against scipy's
    minimum spanning tree and connected components, on random graphs, some of them in pieces."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components, minimum_spanning_tree

    from mapper.solve.pose_graph import spanning_forest

    for _ in range(300):
        n = int(rng.integers(2, 30))
        pairs = {tuple(sorted(rng.choice(n, 2, replace=False).tolist())) for _ in range(int(rng.integers(1, 2 * n)))}
        edges = [(float(rng.random()), a, b) for a, b in sorted(pairs)]
        tree, labels = spanning_forest(n, edges)
        G = csr_matrix(([c for c, _, _ in edges], ([a for _, a, _ in edges], [b for _, _, b in edges])), shape=(n, n))
        T = minimum_spanning_tree(G).tocoo()
        assert tree == sorted(zip(T.row.tolist(), T.col.tolist()))
        ncomp, lab = connected_components(G, directed=False)
        assert len(set(labels)) == ncomp
        assert all((labels[i] == labels[j]) == (lab[i] == lab[j]) for i in range(n) for j in range(n))
        assert all(labels[i] == min(k for k in range(n) if labels[k] == labels[i]) for i in range(n))


def test_observation_weights_of_no_observations():
    """A held-out frame whose markers are all unrefined (OpenCV's corners alone, as the baselines map) has
    no weights to give, and no warning to print."""
    import warnings

    from mapper.solve.mapping import observation_weights

    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert observation_weights(np.zeros(0)).shape == (0,)
        # 1 at the median of the refined ones (0.03 px); a detector corner (0.3 px) a hundredth of that
        np.testing.assert_allclose(observation_weights(np.array([0.02, 0.04, 0.3])), [2.25, 0.5625, 0.01])


def test_free_memory_is_released_on_glibc():
    # the fix of ram map's long-video peak (mapper.heap) must find its calls where CI runs: a silent False
    # would bring back 60 MiB peaks at 10000 frames
    import platform

    from mapper.heap import release_free_memory

    if platform.libc_ver()[0] != "glibc":
        pytest.skip("glibc's allocator only")
    assert release_free_memory()


def test_a_corners_information_shape_is_its_inverse_covariance_over_its_markers_sigma(rng):
    """The bundle adjustment's weights for a refined marker, 1 / sigma_px^2 times its shapes, are the inverses
    of the refiner's covariances: each corner's 2 x 2 block and the four corners' joint 8 x 8; unrefined
    markers and detections from elsewhere stay isotropic and independent."""
    from mapper.corner_information import corner_shapes, joint_shapes, unpack

    A = rng.normal(0, 0.05, (2, 8, 8))
    cov8 = A @ A.transpose(0, 2, 1) + 0.01 ** 2 * np.eye(8)
    cov = np.stack([cov8[:, 2 * k:2 * k + 2, 2 * k:2 * k + 2] for k in range(4)], axis=1)      # (2,4,2,2)
    sigma = np.sqrt(np.trace(cov8, axis1=-2, axis2=-1) / 8)
    refined = np.array([True, False])
    sig = np.array([sigma[0], np.nan])
    c = rng.uniform(0, 100, (2, 4, 2))
    fd = FrameDetections(0, np.array([3, 7]), c, c, refined, sig, np.array([0, 1]), np.array([6.0, 2.0]),
                         corner_shape=corner_shapes(cov, sig, refined), corner_joint=joint_shapes(cov8, sig, refined))
    ids, _, s, shape, joint = fd.usable()
    assert ids.tolist() == [3, 7] and s[1] == pytest.approx(0.3)
    info = shape[0] / s[0] ** 2
    got = np.stack([np.stack([info[:, 0], info[:, 1]], -1), np.stack([info[:, 1], info[:, 2]], -1)], -2)
    np.testing.assert_allclose(got, np.linalg.inv(cov[0]), rtol=1e-4)
    np.testing.assert_allclose(unpack(joint[0]) / s[0] ** 2, np.linalg.inv(cov8[0]), rtol=1e-4,
                               atol=1e-4 * np.abs(np.linalg.inv(cov8[0])).max())
    np.testing.assert_array_equal(shape[1], np.tile([1.0, 0.0, 1.0], (4, 1)))
    np.testing.assert_array_equal(unpack(joint[1]), np.eye(8))
    other = FrameDetections.of(0, [1], c[:1]).usable()
    assert np.array_equal(other[3], np.tile([1.0, 0.0, 1.0], (1, 4, 1))) and np.array_equal(unpack(other[4][0]),
                                                                                            np.eye(8))
