"""Tracking, station checks and exports on a simulated stations video with exact truth."""

import csv
import json
import subprocess
import sys

import numpy as np
import pytest

from estimator.pnp import estimate_pose
from mapper.camera import Camera
from ramdesign.markermap import MarkerMap
from ramdesign.transforms import r_from_R

pytestmark = pytest.mark.slow   # builds CAD, renders video or PDFs

RAM = [sys.executable, "-m", "estimator.main"]


@pytest.fixture(scope="module")
def stations(tmp_path_factory):
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import write_design_without_cad

    root = tmp_path_factory.mktemp("stations")
    write_design_without_cad(DesignConfig().validate(), root)
    res = subprocess.run([*RAM, "simulate", "--design", str(root / "design.yml"), "--trajectory", "stations",
                          "--stations", "3", "--frames", "24", "--seed", "2", "--out", str(root / "sim"), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    sim = root / "sim"
    res = subprocess.run([*RAM, "estimate", str(sim / "video.avi"), "--map", str(sim / "truth_map.yml"), "--camera",
                          str(sim / "camera.yml"), "--out", str(root / "poses.csv"), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    return root


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_poses_csv_columns_and_accuracy(stations):
    rows = _rows(stations / "poses.csv")
    assert list(rows[0]) == ["frame", "time_s", "n_markers", "marker_ids", "reproj_rms_px", "tx_m", "ty_m", "tz_m",
                             "qw", "qx", "qy", "qz", "sigma_pos_mm", "sigma_rot_deg"]
    truth = json.loads((stations / "sim" / "truth.json").read_text())["frames"]
    from ramdesign.transforms import R_from_quat

    pos_err, rot_err, cover = [], [], []
    for r, f in zip(rows, truth):
        T = np.array(f["T_cam_ram"])
        t = np.array([float(r["tx_m"]), float(r["ty_m"]), float(r["tz_m"])])
        R = R_from_quat([float(r[k]) for k in ("qw", "qx", "qy", "qz")])
        e = np.linalg.norm(t - T[:3, 3]) * 1000
        pos_err.append(e)
        rot_err.append(np.degrees(np.linalg.norm(r_from_R(T[:3, :3].T @ R))))
        cover.append(e < 3 * np.sqrt(3) * float(r["sigma_pos_mm"]))
        assert int(r["n_markers"]) >= 3
    assert np.median(pos_err) < 0.3, np.median(pos_err)
    # three static stations: a station's rotation error is its own systematic one (here 0.009, 0.032 and
    # 0.026 deg; 0.010, 0.024, 0.023 with the 60-degree view limit before, which on this scene left out the
    # oblique marker 0 at the second station), so the median is the middle station's; the 0.02 deg goal is
    # bench_estimate's five stations of 30 frames
    assert np.median(rot_err) < 0.03, np.median(rot_err)
    assert np.mean(cover) > 0.7
    side = json.loads((stations / "poses.json").read_text())
    # 3 stations of 8 frames: each station's first frame (and at most its second) must be detected
    assert side["frames_tracked_by_prediction"] >= len(rows) - 2 * 3, side["frames_tracked_by_prediction"]


def test_tone_curve_option_measures_the_curve(stations, tmp_path):
    """``--tone-curve``: the simulated webcam's curve is measured from the first frames, undone (its gamma
    puts mid-grey near a quarter of the way in linear light) and reported; poses as exact as without."""
    sim = stations / "sim"
    out = tmp_path / "poses.csv"
    res = subprocess.run([*RAM, "estimate", str(sim / "video.avi"), "--map", str(sim / "truth_map.yml"), "--camera",
                          str(sim / "camera.yml"), "--out", str(out), "--quiet", "--tone-curve"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    tone = json.loads(out.with_suffix(".json").read_text())["tone_curve"]
    assert tone["modelled"] and 0.15 < tone["mid_grey_linear"] < 0.35, tone
    assert tone["bias_through_px"] < 0.5 * tone["bias_px"], tone
    truth = json.loads((sim / "truth.json").read_text())["frames"]
    err = [np.linalg.norm([float(r["tx_m"]), float(r["ty_m"]), float(r["tz_m"])] - np.array(f["T_cam_ram"])[:3, 3])
           for r, f in zip(_rows(out), truth)]
    assert np.median(err) * 1000 < 0.3, np.median(err)
    plain = json.loads((stations / "poses.json").read_text())
    # the tone curve off by default; the sites' blur and the sharpening always reported
    assert "tone_curve" not in plain and plain["pixel_site_blur"]["edges"] > 0 and plain["sharpening"]["edges"] > 0


def test_check_reports_stations_against_truth(stations, tmp_path):
    res = subprocess.run([*RAM, "check", str(stations / "poses.csv"), "--truth", str(stations / "sim" / "truth.json"),
                          "--report", str(tmp_path / "rep")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    out = json.loads((tmp_path / "rep" / "check.json").read_text())
    assert len(out["stations"]) == 3
    for s in out["stations"]:
        assert s["frames"] == 8
        assert s["accuracy"]["AP_mm"] < 0.15
        # 8 frames of one static pose through a webcam's processing: RP is tenths of a millimetre at 1.2-1.9 m
        assert 0.005 < s["repeatability"]["RP_mm"] < 0.8, s["repeatability"]
    assert (tmp_path / "rep" / "stations.png").stat().st_size > 0
    assert "P1" in res.stderr and "AP_mm" in res.stderr


def test_check_compares_truth_in_the_maps_own_frame(stations, tmp_path):
    # a measured map sits in its own frame (aligned to the design): 5 mm and a degree away from the truth's
    from ramdesign.transforms import T_from_rt, transform_points

    sim = stations / "sim"
    true_map = MarkerMap.load(sim / "truth_map.yml")
    T_off = T_from_rt(np.r_[np.radians([1.0, 0.0, 0.5]), [0.005, -0.002, 0.001]])
    moved = MarkerMap(dictionary=true_map.dictionary,
                      corners_m={i: transform_points(T_off, c) for i, c in true_map.corners_m.items()})
    moved.save(tmp_path / "moved.yml")
    res = subprocess.run([*RAM, "estimate", str(sim / "video.avi"), "--map", str(tmp_path / "moved.yml"), "--camera",
                          str(sim / "camera.yml"), "--out", str(tmp_path / "poses.csv"), "--quiet"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    ap = {}
    for name, extra in (("direct", []), ("aligned", ["--map", str(tmp_path / "moved.yml")])):
        res = subprocess.run([*RAM, "check", str(tmp_path / "poses.csv"), "--truth", str(sim / "truth.json"),
                              "--report", str(tmp_path / name), *extra], capture_output=True, text=True, timeout=120)
        assert res.returncode == 0, res.stderr
        out = json.loads((tmp_path / name / "check.json").read_text())
        ap[name] = max(s["accuracy"]["AP_mm"] for s in out["stations"])
    assert ap["direct"] > 2.0 and ap["aligned"] < 0.15, ap


def test_iso9283_repeatability_formula():
    from estimator.accuracy import station_stats

    rng = np.random.default_rng(4)
    t = rng.normal(0, 1e-4, (200, 3)) + [0.1, 0.2, 1.0]
    R = np.tile(np.eye(3), (200, 1, 1))
    s = station_stats(t, R, t_true=np.array([0.1, 0.2, 1.0]), R_true=np.eye(3))
    l = np.linalg.norm(t - t.mean(0), axis=1) * 1000
    assert s["repeatability"]["RP_mm"] == pytest.approx(l.mean() + 3 * l.std(ddof=1))
    assert s["accuracy"]["AP_mm"] == pytest.approx(np.linalg.norm(t.mean(0) - [0.1, 0.2, 1.0]) * 1000)


def test_blinking_marker_is_rejected(stations):
    sim = stations / "sim"
    mm = MarkerMap.load(sim / "truth_map.yml")
    cam = Camera.load(sim / "camera.yml")
    f = json.loads((sim / "truth.json").read_text())["frames"][0]
    T = np.array(f["T_cam_ram"])
    ids = np.array(sorted(int(i) for i in f["corners_px"]))
    corners = np.array([f["corners_px"][str(i)] for i in ids])
    corners[0] += 6.0                                   # one marker misplaced by 6 px
    est = estimate_pose(ids, corners, mm.corners_m, cam)
    assert int(ids[0]) in est.rejected_ids
    assert np.linalg.norm(est.T_cam_map[:3, 3] - T[:3, 3]) < 1e-4


def test_stream_to_stdout_and_frames_without_a_pose(stations, tmp_path):
    import cv2

    sim = stations / "sim"
    folder = tmp_path / "imgs"
    folder.mkdir()
    cap = cv2.VideoCapture(str(sim / "video.avi"))
    ok, fr = cap.read()
    cv2.imwrite(str(folder / "f1.png"), fr)
    cv2.imwrite(str(folder / "f2.png"), np.full_like(fr, 90))     # nothing to see
    res = subprocess.run([*RAM, "estimate", str(folder), "--map", str(sim / "truth_map.yml"), "--camera",
                          str(sim / "camera.yml"), "--out", "-"], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    lines = res.stdout.strip().splitlines()
    assert len(lines) == 3
    assert lines[1].split(",")[5] != "" and lines[2].split(",")[5] == ""


@pytest.mark.parametrize("fmt", ["aruco", "opencv", "json", "csv"])
def test_export_formats(stations, tmp_path, fmt):
    import cv2

    sim = stations / "sim"
    out = tmp_path / f"map.{fmt}"
    res = subprocess.run([*RAM, "export", str(sim / "truth_map.yml"), "--format", fmt, "--out", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    mm = MarkerMap.load(sim / "truth_map.yml")
    if fmt == "aruco":
        back = MarkerMap.load(out)
        assert back.ids == mm.ids
    elif fmt == "json":
        assert len(json.loads(out.read_text())["markers"]) == 13
    elif fmt == "csv":
        assert len(out.read_text().strip().splitlines()) == 1 + 13 * 4
    else:
        # the documented two-line loader, then OpenCV's own board pose
        fs = cv2.FileStorage(str(out), cv2.FILE_STORAGE_READ)
        board = cv2.aruco.Board(fs.getNode("obj_points").mat().reshape(-1, 4, 3),
                                cv2.aruco.getPredefinedDictionary(int(fs.getNode("dictionary_id").real())),
                                fs.getNode("ids").mat().ravel())
        f = json.loads((sim / "truth.json").read_text())["frames"][0]
        ids = np.array(sorted(int(i) for i in f["corners_px"]))
        corners = [np.array(f["corners_px"][str(i)], np.float32).reshape(1, 4, 2) for i in ids]
        obj, img = board.matchImagePoints(corners, ids.reshape(-1, 1))
        cam = Camera.load(sim / "camera.yml")
        ok, rvec, tvec = cv2.solvePnP(obj, img, cam.K, cam.dist)
        assert ok and np.linalg.norm(tvec.ravel() - np.array(f["T_cam_ram"])[:3, 3]) < 1e-3


def test_bad_input(stations, tmp_path):
    sim = stations / "sim"
    empty = tmp_path / "empty.yml"
    empty.write_text("%YAML:1.0\n---\naruco_bc_dict: ARUCO_MIP_36h12\naruco_bc_nmarkers: 0\naruco_bc_mInfoType: 1\n"
                     "aruco_bc_markers: []\n")
    pix = tmp_path / "pix.yml"
    pix.write_text((sim / "truth_map.yml").read_text().replace("aruco_bc_mInfoType: 1", "aruco_bc_mInfoType: 0"))
    unknown = tmp_path / "unknown.yml"
    unknown.write_text((sim / "truth_map.yml").read_text().replace("ARUCO_MIP_36h12", "FANCY_DICT"))
    ids = tmp_path / "ids.yml"
    ids.write_text((sim / "truth_map.yml").read_text().replace("{ id: 12,", "{ id: 400,"))
    cases = [([str(sim / "video.avi"), "--map", str(empty)], "no markers"),
             ([str(sim / "video.avi"), "--map", str(ids)], "do not exist"),
             ([str(sim / "video.avi"), "--map", str(pix)], "meters"),
             ([str(sim / "video.avi"), "--map", str(unknown)], "FANCY_DICT"),
             ([str(tmp_path / "none.avi"), "--map", str(sim / "truth_map.yml")], "not found")]
    for args, needle in cases:
        out = tmp_path / "p.csv"
        res = subprocess.run([*RAM, "estimate", *args, "--camera", str(sim / "camera.yml"), "--out", str(out)],
                             capture_output=True, text=True, timeout=60)
        assert res.returncode == 2 and needle in res.stderr and "Traceback" not in res.stderr, res.stderr
        assert not out.exists()
    res = subprocess.run([*RAM, "check", str(sim / "camera.yml")], capture_output=True, text=True)
    assert res.returncode == 2 and "not a ram estimate poses CSV" in res.stderr


def test_occlusion_study_precision_grows_with_markers(stations, tmp_path):
    sim = stations / "sim"
    res = subprocess.run([*RAM, "check", str(stations / "poses.csv"), "--truth", str(sim / "truth.json"),
                          "--occlusion", "--input", str(sim / "video.avi"), "--map", str(sim / "truth_map.yml"),
                          "--camera", str(sim / "camera.yml"), "--report", str(tmp_path / "rep")],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    occ = json.loads((tmp_path / "rep" / "check.json").read_text())["occlusion"]
    assert len(occ) == 3
    for st in occ.values():
        by = {int(k): v for k, v in st["by_count"].items()}
        assert len(by) >= 3
        assert by[max(by)]["RP_mm_mean"] < by[1]["RP_mm_mean"]      # all markers beat one marker
    res = subprocess.run([*RAM, "check", str(stations / "poses.csv"), "--occlusion"], capture_output=True, text=True)
    assert res.returncode == 2 and "--input" in res.stderr


def test_tcp_columns_with_handeye(stations, tmp_path):
    from estimator.handeye import HandEye

    sim = stations / "sim"
    X = np.eye(4)
    X[:3, 3] = [1.0, 0.5, 0.8]
    Z = np.eye(4)
    Z[:3, 3] = [0.0, 0.0, -0.01]
    HandEye(X, Z).save(tmp_path / "he.yml")
    out = tmp_path / "tcp.csv"
    res = subprocess.run([*RAM, "estimate", str(sim / "video.avi"), "--map", str(sim / "truth_map.yml"), "--camera",
                          str(sim / "camera.yml"), "--handeye", str(tmp_path / "he.yml"), "--tcp-offset", "0,0,0.1",
                          "--out", str(out), "--quiet"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    rows = _rows(out)
    assert "tcp_x_m" in rows[0]
    r = rows[0]
    t = np.array([float(r["tx_m"]), float(r["ty_m"]), float(r["tz_m"])])
    from ramdesign.transforms import R_from_quat

    R = R_from_quat([float(r[k]) for k in ("qw", "qx", "qy", "qz")])
    # base <- cam <- ram <- flange <- tcp, with T_ram_flange = Z^-1 and the TCP 0.1 m along the flange z
    expect = X[:3, 3] + R @ (np.array([0, 0, 0.01]) + np.array([0, 0, 0.1])) + t
    np.testing.assert_allclose([float(r["tcp_x_m"]), float(r["tcp_y_m"]), float(r["tcp_z_m"])], expect, atol=1e-6)


def test_silent_successes_say_what_went_wrong(stations, tmp_path):
    """A map whose markers never appear warns (exit 0, the CSV still written); checking a file with no pose
    at all is an error that says so."""
    import cv2

    sim = stations / "sim"
    other = tmp_path / "other.yml"
    mm = MarkerMap.load(sim / "truth_map.yml")
    MarkerMap("DICT_4X4_50", {i: mm.corners_m[i] for i in mm.ids if i < 50}).save(other)
    folder = tmp_path / "imgs"
    folder.mkdir()
    ok, fr = cv2.VideoCapture(str(sim / "video.avi")).read()
    for k in range(3):
        cv2.imwrite(str(folder / f"f{k}.png"), fr)
    out = tmp_path / "p.csv"
    res = subprocess.run([*RAM, "estimate", str(folder), "--map", str(other), "--camera", str(sim / "camera.yml"),
                          "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and out.exists(), res.stderr
    assert "warning: none of the map's" in res.stderr and "gave a pose in 3 frames" in res.stderr, res.stderr
    res = subprocess.run([*RAM, "check", str(out)], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "none of its 3 frames has a pose" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1
