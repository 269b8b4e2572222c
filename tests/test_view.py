"""``ram view``'s scene, without a browser: what the page will show is read from the files correctly (the
browser tests in test_demo.py check that it reaches the page), and bad invocations are refused in one line."""

import json
import subprocess
import sys

import numpy as np
import pytest

from ramdesign.config import DesignConfig
from ramdesign.markermap import MarkerMap

from estimator.view.scene import is_design, load_scene


@pytest.fixture
def mapped(tmp_path, rng):
    """A design map, a 'measured' map with a known shift per marker, and the map.json that ram map writes."""
    design = DesignConfig().validate().design_map()
    (tmp_path / "design").mkdir()
    design.save(tmp_path / "design" / "design.yml")
    (tmp_path / "design" / "design.json").write_text("{}")
    shift_m = {i: rng.normal(0, 2e-4, 3) for i in design.ids}
    measured = MarkerMap(design.dictionary, {i: c + shift_m[i] for i, c in design.corners_m.items()})
    measured.save(tmp_path / "map.yml")
    cov = (np.eye(3) * (0.004 ** 2))[None].repeat(4, 0)
    info = {"frame": "RAM (aligned to the design by the marker corners)", "design": "design/design.yml",
            "markers": {str(i): {"observations": 100 + i, "reprojection_rms_px": 0.05, "corner_sigma_mm": 0.004,
                                 "corner_covariance_mm2": cov.tolist()} for i in design.ids},
            "camera_poses": {"frames": [0, 1], "image_size": [1280, 720], "camera_matrix": np.eye(3).tolist(),
                             "T_map_cam": [np.eye(4).tolist()] * 2}}
    (tmp_path / "map.json").write_text(json.dumps(info))
    return tmp_path, design, shift_m


def test_a_map_shows_its_deviation_from_the_design_it_records(mapped):
    folder, design, shift_m = mapped
    scene = load_scene(folder / "map.yml")                # the design is found through map.json
    assert scene.kind == "map" and len(scene.markers) == 13 and scene.has_deviations
    for m in scene.markers:
        assert m.deviation_mm == pytest.approx(np.linalg.norm(shift_m[m.id]) * 1000, abs=1e-5)   # the YAML keeps 0.1 um
        assert m.observations == 100 + m.id
        assert np.allclose(m.centre_cov_mm2(), np.eye(3) * 0.004 ** 2)
    assert scene.describe().startswith("13 markers mapped, deviation from the design")
    assert len(scene.camera_poses) == 2 and scene.image_size == (1280, 720)
    # the design on its own is a design
    d = load_scene(folder / "design" / "design.yml")
    assert d.kind == "design" and d.describe() == "13 markers, as designed" and not d.has_deviations
    assert is_design(folder / "design" / "design.yml") and not is_design(folder / "map.yml")


def test_stations_of_a_poses_file_carry_iso_rp(tmp_path, rng):
    from estimator.accuracy import iso9283_rp
    from estimator.poses_csv import COLUMNS

    rows = [",".join(COLUMNS)]
    t_all = []
    for k in range(30):
        station = k // 15
        t = np.array([0.1 * station, 0.0, 1.0]) + rng.normal(0, 2e-5, 3)
        t_all.append(t)
        rows.append(f"{k},{k / 30},4,1 2 3 4,0.05,{t[0]},{t[1]},{t[2]},1,0,0,0,0.01,0.001")
    (tmp_path / "poses.csv").write_text("\n".join(rows) + "\n")
    from estimator.view.scene import load_stations

    st = load_stations(tmp_path / "poses.csv")
    assert [len(s.frames) for s in st] == [15, 15]
    assert st[1].rp_mm == pytest.approx(iso9283_rp(np.array(t_all[15:]))["RP_mm"])
    assert np.allclose(st[1].T_cam_map[:3, 3], np.mean(t_all[15:], axis=0))


@pytest.mark.parametrize("args, says", [
    (["--live", "0"], "--live tracks the target: give --camera"),
    (["--camera", "cam.yml"], "--camera is for --live"),
    (["--port", "70000"], "--port must be 0..65535"),
])
def test_bad_view_invocations_are_refused(mapped, args, says):
    folder, _, _ = mapped
    res = subprocess.run([sys.executable, "-m", "estimator.main", "view", str(folder / "map.yml"), "--no-browser",
                          *args], capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and says in res.stderr and "Traceback" not in res.stderr, res.stderr


def test_a_map_not_in_the_ram_frame_is_not_compared_with_a_design(mapped):
    from ramdesign.errors import UserError

    folder, _, _ = mapped
    info = json.loads((folder / "map.json").read_text())
    info["frame"] = "marker 3 (the most seen)"
    (folder / "map.json").write_text(json.dumps(info))
    with pytest.raises(UserError, match="not in the RAM frame"):
        load_scene(folder / "map.yml")
