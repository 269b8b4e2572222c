"""`ram simulate`: outputs, truth that matches the pictures, determinism, trajectories, bad input."""

import json
import subprocess
import sys

import numpy as np
import pytest

from mapper.camera import Camera, thesis_webcam
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel
from ramdesign.config import DesignConfig
from ramdesign.transforms import invert_T, transform_points

RAM = [sys.executable, "-m", "estimator.main"]


@pytest.fixture(scope="module")
def design(tmp_path_factory):
    """design.yml + design.json without building CAD (the simulator reads only these two)."""
    from ramdesign.design_cmd import write_design_without_cad

    return write_design_without_cad(DesignConfig().validate(), tmp_path_factory.mktemp("design"))


@pytest.fixture(scope="module")
def small_camera(tmp_path_factory):
    cam = thesis_webcam().scaled(0.5)
    path = tmp_path_factory.mktemp("cam") / "camera.yml"
    cam.save(path)
    return cam, path


def _model(design, **built):
    m = TargetModel.from_design(design)
    return m.as_built(np.random.default_rng(1), **built) if built else m


def test_cli_writes_video_camera_and_truth(design, small_camera, tmp_path):
    import cv2

    cam, cam_path = small_camera
    out = tmp_path / "sim"
    res = subprocess.run([*RAM, "simulate", "--design", str(design), "--camera", str(cam_path), "--trajectory",
                          "stations", "--stations", "2", "--frames", "6", "--out", str(out), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    truth = json.loads((out / "truth.json").read_text())
    assert truth["units"] == "m" and len(truth["markers"]) == 13 and len(truth["frames"]) == 6
    for mid, c in truth["markers"].items():
        assert np.array(c).shape == (4, 3)
    f0 = truth["frames"][0]
    assert np.array(f0["T_cam_ram"]).shape == (4, 4) and len(f0["corners_px"]) >= 4
    cap = cv2.VideoCapture(str(out / "video.avi"))
    n = 0
    while True:
        ok, fr = cap.read()
        if not ok:
            break
        assert fr.shape[:2] == (cam.height, cam.width)
        n += 1
    assert n == 6
    assert Camera.load(out / "camera.yml").width == cam.width
    assert (out / "preview.png").stat().st_size > 0
    # station frames repeat their pose, stations differ
    T = [np.array(f["T_cam_ram"]) for f in truth["frames"]]
    assert np.allclose(T[0], T[2]) and not np.allclose(T[0], T[3])


def test_truth_corners_are_the_projection_of_the_truth_markers(design, small_camera):
    cam, _ = small_camera
    model = _model(design, offset_rms_mm=0.8, turn_rms_deg=0.8)
    sim = Simulator(model, cam, SimConfig(frames=5))
    corners = {s.marker_id: s.corners_m() for s in model.stickers}
    for k in range(0, 5, 2):
        _, truth = sim.frame(k)
        T = np.array(truth["T_cam_ram"])
        for mid, uv in truth["corners_px"].items():
            expect = cam.project(transform_points(T, corners[int(mid)]))
            np.testing.assert_allclose(uv, expect, atol=1e-9)


def test_detected_corners_land_on_the_truth(design):
    """A clean frame of the linear sensor, detected with OpenCV: no offset between picture and truth (mean
    error ~ 0). (Through a camera's tone curve OpenCV's corners shrink: that is the corner refiner's test.)"""
    import cv2

    cam = thesis_webcam()
    model = _model(design)
    cfg = SimConfig(trajectory="orbit", frames=8, noise_sigma_dn=0.0, shot_noise_dn=0.0, blur_px=(0.5, 0.5),
                    vignetting=0.0, exposure_jitter=0.0, camera_profile="linear")
    sim = Simulator(model, cam, cfg)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(model.config.dict_info.cv_dictionary(), params)
    errs = []
    for k in (0, 3, 6):
        img, truth = sim.frame(k)
        c, ids, _ = det.detectMarkers(img)
        assert ids is not None
        for cc, i in zip(c, ids.ravel()):
            assert str(i) in truth["corners_px"], f"detected id {i} is not visible in the truth"
            errs.append(cc.reshape(4, 2) - np.array(truth["corners_px"][str(i)]))
    e = np.concatenate(errs)
    assert len(e) >= 40
    assert np.median(np.linalg.norm(e, axis=1)) < 0.5
    # no shift: a half-pixel convention slip would show as 0.5 px here (OpenCV itself is off by ~0.1)
    assert np.linalg.norm(e.mean(axis=0)) < 0.25


def test_h264_video_decodes_to_the_frames_it_encoded(design, small_camera, tmp_path):
    """``--h264-crf``: an H.264 MP4 (libx264) in place of the MJPEG AVI, whose decoded frames are the
    rendered ones up to the codec's loss (mostly the sensor noise it smooths: 3.3 grey levels on average
    at CRF 18; no offset, which a range mismatch would give: 5-6), and whose truth says so."""
    import cv2

    cam, cam_path = small_camera
    out = tmp_path / "sim"
    res = subprocess.run([*RAM, "simulate", "--design", str(design), "--camera", str(cam_path), "--frames", "8",
                          "--h264-crf", "18", "--out", str(out), "--quiet"], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    assert (out / "video.mp4").exists() and not (out / "video.avi").exists()
    truth = json.loads((out / "truth.json").read_text())
    assert "H.264 CRF 18" in truth["camera_processing"] and truth["simulation"]["h264_crf"] == 18
    sim = Simulator(TargetModel.from_design(design), cam, SimConfig(frames=8, h264_crf=18))
    cap = cv2.VideoCapture(str(out / "video.mp4"))
    decoded = []
    while True:
        ok, fr = cap.read()
        if not ok:
            break
        decoded.append(cv2.cvtColor(fr, cv2.COLOR_BGR2GRAY).astype(float))
    assert len(decoded) == 8
    for k in (0, 7):
        rendered = sim.frame(k)[0].astype(float)       # the frame before the codec
        assert abs(np.mean(decoded[k] - rendered)) < 1.0 and np.mean(np.abs(decoded[k] - rendered)) < 5.0, (
            np.mean(decoded[k] - rendered), np.mean(np.abs(decoded[k] - rendered)))


def test_deterministic_for_a_seed(design, small_camera):
    cam, _ = small_camera
    model = _model(design)
    a = Simulator(model, cam, SimConfig(frames=4, seed=3)).frame(2)
    b = Simulator(model, cam, SimConfig(frames=4, seed=3)).frame(2)
    c = Simulator(model, cam, SimConfig(frames=4, seed=4)).frame(2)
    assert np.array_equal(a[0], b[0]) and a[1] == b[1]
    assert not np.array_equal(a[0], c[0])


def test_frames_rendered_on_threads_are_the_serial_ones(design, small_camera):
    """``ram simulate`` renders ahead on threads; each frame's own generator makes the order irrelevant."""
    from mapper.sim.simulate_cmd import rendered_in_order

    cam, _ = small_camera
    sim = Simulator(_model(design), cam, SimConfig(frames=6, seed=3, occluder_prob=0.5, camera_profile="webcam"))
    threaded = list(rendered_in_order(sim, workers=3))
    assert len(threaded) == 6
    for k, (img, truth) in enumerate(threaded):
        serial = sim.camera_image(k)
        assert np.array_equal(img, serial[0]) and truth == serial[1]


def test_as_built_deviations_have_the_asked_size(design):
    base = _model(design)
    built = base.as_built(np.random.default_rng(5), offset_rms_mm=1.0, turn_rms_deg=1.0)
    d_mm = [np.linalg.norm((b.T_ram_marker[:3, 3] - a.T_ram_marker[:3, 3])) * 1000
            for a, b in zip(base.stickers, built.stickers)]
    assert 0.4 < np.sqrt(np.mean(np.square(d_mm))) < 2.0
    same = base.as_built(np.random.default_rng(5), offset_rms_mm=0.0, turn_rms_deg=0.0)
    for a, b in zip(base.stickers, same.stickers):
        np.testing.assert_allclose(a.corners_m(), b.corners_m(), atol=1e-15)
    scaled = base.as_built(np.random.default_rng(5), offset_rms_mm=0.0, turn_rms_deg=0.0, scale=1.01)
    s = scaled.stickers[5]
    assert np.linalg.norm(s.T_ram_marker[:3, 3]) == pytest.approx(1.01 * np.linalg.norm(base.stickers[5].T_ram_marker[:3, 3]))
    assert s.marker_m == base.stickers[5].marker_m       # paper markers keep their size


@pytest.mark.parametrize("kind,lo,hi", [("orbit", 0.45, 0.9), ("stations", 1.15, 1.91), ("handheld", 0.44, 0.91)])
def test_trajectory_distances(design, small_camera, kind, lo, hi):
    cam, _ = small_camera
    model = _model(design)
    sim = Simulator(model, cam, SimConfig(trajectory=kind, frames=50))
    centre = np.array([0, 0, model.config.geometry.height_mm / 2000])
    d = [np.linalg.norm(invert_T(T)[:3, 3] - centre) for T in sim.trajectory.T_cam_ram]
    assert lo - 0.01 <= min(d) and max(d) <= hi + 0.01
    assert max(d) - min(d) > 0.5 * (hi - lo)
    if kind != "stations":
        el = [np.degrees(np.arcsin((invert_T(T)[2, 3] - centre[2]) / dd)) for T, dd in zip(sim.trajectory.T_cam_ram, d)]
        assert 8 <= min(el) and max(el) <= 77


@pytest.mark.parametrize("args,needle", [
    (["--frames", "0"], "--frames"),
    (["--distance-m", "0.05,0.1"], "inside"),
    (["--jpeg-quality", "0"], "jpeg"),
    (["--h264-crf", "60"], "--h264-crf"),
    (["--trajectory", "spiral"], "invalid choice"),
])
def test_bad_input(design, tmp_path, args, needle):
    out = tmp_path / "sim"
    res = subprocess.run([*RAM, "simulate", "--design", str(design), "--out", str(out), "--frames", "3", *args],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and needle in res.stderr and "Traceback" not in res.stderr
    assert not out.exists()


def test_bad_design_and_camera_files(design, tmp_path):
    out = tmp_path / "sim"
    res = subprocess.run([*RAM, "simulate", "--design", str(tmp_path / "nope.yml"), "--out", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "not found" in res.stderr
    bad = tmp_path / "cam.yml"
    bad.write_text("%YAML:1.0\n---\nimage_width: 640\n")
    res = subprocess.run([*RAM, "simulate", "--design", str(design), "--camera", str(bad), "--out", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "image_height is missing" in res.stderr
    lonely = tmp_path / "lonely" / "design.yml"
    lonely.parent.mkdir()
    lonely.write_text(design.read_text())
    res = subprocess.run([*RAM, "simulate", "--design", str(lonely), "--out", str(out)], capture_output=True, text=True)
    assert res.returncode == 2 and "design.json" in res.stderr
    assert not out.exists()
