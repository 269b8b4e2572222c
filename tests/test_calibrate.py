"""Camera calibration: the printed board, real photos and videos against references, synthetic truth."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mapper.calibration.board import BoardConfig
from mapper.sim.board_layer import board_layer
from mapper.calibration.calibrate import BoardView, calibrate_views, detect_views
from mapper.camera import Camera, thesis_webcam
from mapper.detection.video import open_video
from ramdesign.errors import UserError

RAM = [sys.executable, "-m", "estimator.main"]
DATA = Path(__file__).parent / "data"


def test_board_pdf_prints_at_exact_scale(tmp_path):
    import cv2

    res = subprocess.run([*RAM, "board", "--out", str(tmp_path / "b"), "--quiet"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    cfg = BoardConfig.load(tmp_path / "b" / "board.yml")
    assert (cfg.squares_x, cfg.squares_y, cfg.square_mm, cfg.marker_mm) == (7, 5, 30.0, 22.0)
    pdf = tmp_path / "b" / "board.pdf"
    assert b"/PrintScaling /None" in pdf.read_bytes()
    subprocess.run(["pdftoppm", "-r", "300", "-gray", "-png", str(pdf), str(tmp_path / "p")], check=True)
    img = cv2.imread(str(next(tmp_path.glob("p*.png"))), cv2.IMREAD_GRAYSCALE)
    cc, ci, _, _ = cv2.aruco.CharucoDetector(cfg.cv_board()).detectBoard(img)
    assert ci is not None and len(ci) == (cfg.squares_x - 1) * (cfg.squares_y - 1)
    # neighbouring inner corners are one square apart: 30 mm at 300 dpi
    pts = {int(i): p for i, p in zip(ci.ravel(), cc.reshape(-1, 2))}
    n = cfg.squares_x - 1
    d = [np.linalg.norm(pts[k + 1] - pts[k]) for k in pts if (k + 1) in pts and (k + 1) % n]
    assert np.mean(d) * 25.4 / 300 == pytest.approx(cfg.square_mm, rel=0.002)


def test_opencv_tutorial_photos_match_opencvs_own_calibration():
    import cv2

    board = BoardConfig(5, 7, 40.0, 20.0, "DICT_6X6_250").validate()
    src = open_video(DATA / "opencv_aruco_calibration")
    views, _ = detect_views(src, board, progress=False)
    assert len(views) == 4
    cal = calibrate_views(views, board, src.size)
    fs = cv2.FileStorage(str(DATA / "opencv_aruco_calibration" / "tutorial_camera_charuco.yml"), cv2.FILE_STORAGE_READ)
    K = fs.getNode("camera_matrix").mat()
    for (i, j) in ((0, 0), (1, 1), (0, 2), (1, 2)):
        assert cal.camera.K[i, j] == pytest.approx(K[i, j], rel=0.03)
    assert cal.rms_px < 0.3


def _reference(cam: int) -> np.ndarray:
    text = (DATA / "caliscope" / "camera_array.toml").read_text()
    block = text.split(f"[cameras.{cam}]")[1]
    nums = [float(x) for x in re.search(r"matrix = \[\[(.*?)\]\]", block, re.S).group(1).replace("[", "")
            .replace("]", "").split(",")]
    return np.array(nums).reshape(3, 3)


@pytest.mark.parametrize("cam", [0, 1, 2, 3])
def test_caliscope_webcam_videos_match_the_reference(cam):
    board = BoardConfig(4, 5, 54.0, 40.5, "DICT_4X4_1000").validate()
    src = open_video(DATA / "caliscope" / f"cam_{cam}.mp4")
    views, _ = detect_views(src, board, invert=True, flip=(cam == 1), progress=False)
    cal = calibrate_views(views, board, src.size)
    ref = _reference(cam)
    for (i, j) in ((0, 0), (1, 1), (0, 2), (1, 2)):
        assert cal.camera.K[i, j] == pytest.approx(ref[i, j], rel=0.05), (i, j)


def test_synthetic_views_recover_the_truth_within_two_sigma(rng):
    import cv2

    from mapper.camera.rays import RayMap
    from mapper.sim.render import render_layers
    from ramdesign.transforms import R_from_r

    board = BoardConfig(7, 5, 30.0, 22.0, "DICT_5X5_100").validate()
    layer, _ = board_layer(board)
    cam = thesis_webcam().scaled(0.5)
    rays = RayMap.of(cam)
    det = cv2.aruco.CharucoDetector(board.cv_board())
    views = []
    centre = np.array([board.squares_x * board.square_mm / 2000, -board.squares_y * board.square_mm / 2000, 0])
    for k in range(25):
        R = R_from_r(rng.normal(0, 0.45, 3)) @ np.diag([1.0, -1.0, -1.0])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.r_[rng.uniform(-0.08, 0.08), rng.uniform(-0.05, 0.05), rng.uniform(0.35, 0.6)] - R @ centre
        val, cov = render_layers(rays, [layer], T, {})
        img = cv2.GaussianBlur(((val + (1 - cov) * 0.4) * 230).astype(np.float32), (0, 0), 0.6)
        img = np.clip(np.rint(img + rng.normal(0, 1.5, img.shape)), 0, 255).astype(np.uint8)
        cc, ci, _, _ = det.detectBoard(img)
        if ci is not None and len(ci) >= 8:
            views.append(BoardView(k, ci.ravel(), cc.reshape(-1, 2).astype(float)))
    assert len(views) >= 15
    cal = calibrate_views(views, board, (cam.width, cam.height))
    for name, (i, j) in zip(("fx", "fy", "cx", "cy"), ((0, 0), (1, 1), (0, 2), (1, 2))):
        assert abs(cal.camera.K[i, j] - cam.K[i, j]) < 2 * cal.std_intrinsics[name], name


def test_cli_writes_camera_and_report(tmp_path):
    out = tmp_path / "camera.yml"
    res = subprocess.run([*RAM, "calibrate", str(DATA / "opencv_aruco_calibration"), "--squares", "5x7",
                          "--square-mm", "40", "--marker-mm", "20", "--dictionary", "DICT_6X6_250", "--out", str(out),
                          "--report", str(tmp_path / "rep")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    cam = Camera.load(out)
    assert (cam.width, cam.height) == (640, 480)
    import json

    side = json.loads(out.with_suffix(".json").read_text())
    assert side["rms_px"] < 0.3 and len(side["views_used"]) == 4 and side["std_dev"]["fx"] > 0
    assert any("views" in w for w in side["warnings"])          # 4 views: it warns
    assert (tmp_path / "rep" / "coverage.png").stat().st_size > 0
    assert (tmp_path / "rep" / "calibration.pdf").stat().st_size > 0


@pytest.mark.parametrize("args,needle", [
    (["--squares", "5x7", "--square-mm", "40", "--marker-mm", "20", "--dictionary", "DICT_5X5_100"], "no ChArUco board"),
    (["--squares", "4x4", "--square-mm", "40", "--marker-mm", "20", "--dictionary", "DICT_6X6_250"], "but no 4x4"),
    (["--squares", "5x7", "--square-mm", "40", "--marker-mm", "50", "--dictionary", "DICT_6X6_250"], "smaller than"),
    (["--square-mm", "40"], "--board"),
])
def test_bad_input(tmp_path, args, needle):
    out = tmp_path / "camera.yml"
    res = subprocess.run([*RAM, "calibrate", str(DATA / "opencv_aruco_calibration"), *args, "--out", str(out),
                          "--quiet"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_too_few_views_and_missing_input(tmp_path):
    import shutil

    few = tmp_path / "few"
    few.mkdir()
    for k in range(2):
        shutil.copy(DATA / "opencv_aruco_calibration" / f"img_0{k}.jpg", few)
    board = BoardConfig(5, 7, 40.0, 20.0, "DICT_6X6_250").validate()
    src = open_video(few)
    views, _ = detect_views(src, board, progress=False)
    with pytest.raises(UserError, match="at least 4"):
        calibrate_views(views, board, src.size)
    with pytest.raises(UserError, match="not found"):
        open_video(tmp_path / "nothing.mp4")


def test_an_existing_board_is_described_and_calibrates_with_its_inversion(tmp_path):
    """caliscope's 4x5 board (printed white on black, too big for ram board's paper): ram board --describe
    writes its board.yml with the inversion, and ram calibrate --board takes it with no further flag."""
    res = subprocess.run([*RAM, "board", "--squares", "4x5", "--square-mm", "54", "--marker-mm", "40.5",
                          "--dictionary", "DICT_4X4_1000", "--invert", "--out", str(tmp_path / "no_describe")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "--describe" in res.stderr, res.stderr
    res = subprocess.run([*RAM, "board", "--squares", "4x5", "--square-mm", "54", "--marker-mm", "40.5",
                          "--dictionary", "DICT_4X4_1000", "--invert", "--describe", "--out", str(tmp_path / "b")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["board.yml"]
    assert BoardConfig.load(tmp_path / "b" / "board.yml") == BoardConfig(4, 5, 54.0, 40.5, "DICT_4X4_1000",
                                                                         inverted=True)
    out = tmp_path / "cam.yml"
    res = subprocess.run([*RAM, "calibrate", str(DATA / "caliscope" / "cam_0.mp4"), "--board",
                          str(tmp_path / "b" / "board.yml"), "--out", str(out)], capture_output=True, text=True,
                         timeout=300)
    assert res.returncode == 0, res.stderr
    from mapper.camera import Camera

    assert Camera.load(out).K[0, 0] == pytest.approx(_reference(0)[0, 0], rel=0.05)


def test_a_mirrored_video_names_flip(tmp_path):
    res = subprocess.run([*RAM, "calibrate", str(DATA / "caliscope" / "cam_1.mp4"), "--squares", "4x5", "--square-mm",
                          "54", "--marker-mm", "40.5", "--dictionary", "DICT_4X4_1000", "--invert",
                          "--out", str(tmp_path / "cam.yml")], capture_output=True, text=True, timeout=300)
    assert res.returncode == 2 and "--flip" in res.stderr, res.stderr
