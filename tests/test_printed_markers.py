"""`ram design --print-markers`: two-colour 3MFs that slice as two-extruder prints, with the dark cells
exactly where the design map puts the markers."""

import re
import shutil
import subprocess
import sys

import numpy as np
import pytest

from ramdesign.config import DesignConfig
from ramdesign.design_cmd import run_design
from ramdesign.errors import UserError
from ramdesign.markermap import MarkerMap
from ramdesign.threemf import read_3mf_volumes


pytestmark = pytest.mark.slow   # builds CAD, renders video or PDFs

@pytest.fixture(scope="module")
def printed(tmp_path_factory):
    cfg = DesignConfig(print_markers=True).validate()
    out = tmp_path_factory.mktemp("printed") / "design"
    summary = run_design(cfg, out, quiet=True)
    return cfg, out, summary


def test_every_part_slices_as_a_two_extruder_print(printed, tmp_path):
    cfg, out, summary = printed
    exe = shutil.which("prusa-slicer")
    assert exe, "prusa-slicer is not installed: run `make test`"
    w, d, h = cfg.bed_mm
    parts = sorted((out / "parts").glob("*.3mf"))
    assert len(parts) == len(summary["parts"])
    for p in parts:
        g = tmp_path / (p.stem + ".gcode")
        res = subprocess.run([exe, "--export-gcode", "--bed-shape", f"0x0,{w:g}x0,{w:g}x{d:g},0x{d:g}",
                              "--max-print-height", f"{h:g}", "--dont-arrange", "--skirts", "0", "--brim-width", "0",
                              "--nozzle-diameter", "0.4,0.4", "--filament-diameter", "1.75,1.75",
                              "--temperature", "210,210", "--first-layer-temperature", "210,210",
                              "--extruder-offset", "0x0,0x0", "--output", str(g), str(p)],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        text = g.read_text()
        used = [float(v) for v in re.search(r"; filament used \[mm\] = ([\d., ]+)", text).group(1).split(",")]
        assert len(used) == 2 and used[0] > 100 and used[1] > 10, (p.name, used)
        assert re.search(r"^T1", text, re.M)


def test_dark_cells_decode_where_the_map_says(printed):
    import cv2

    cfg, out, _ = printed
    vols = read_3mf_volumes(out / "ram_2color.3mf")
    assert vols["body"][2] == 1 and vols["markers"][2] == 2
    V, F, _ = vols["markers"]
    dmap = MarkerMap.load(out / "design.yml")
    det = cv2.aruco.ArucoDetector(cfg.dict_info.cv_dictionary())
    px_per_mm = 10.0
    for face, mid in cfg.marker_ids().items():
        T = cfg.T_ram_marker(face)
        n, c0 = T[:3, 2], T[:3, 3]
        tri = V[F]                                                   # (m,3,3)
        on_face = np.all(np.abs((tri - c0) @ n) < 1e-3, axis=1)      # the inlays' top faces, flush with the face
        near = np.linalg.norm(tri.mean(axis=1) - c0, axis=1) < cfg.edge_mm
        local = (tri[on_face & near] - c0) @ T[:3, :2]               # face coordinates, mm
        size = int((cfg.marker_mm + 2 * cfg.quiet_mm) * px_per_mm)
        img = np.full((size, size), 255, np.uint8)
        to_px = lambda p: np.stack([(p[..., 0] + size / px_per_mm / 2) * px_per_mm,
                                    (size / px_per_mm / 2 - p[..., 1]) * px_per_mm], axis=-1)
        for t in local:
            # OpenCV puts pixel centres at integers: continuous coordinates are half a pixel further on
            cv2.fillConvexPoly(img, np.round((to_px(t) - 0.5) * 16).astype(np.int32), 0, cv2.LINE_AA, shift=4)
        c, ids, _ = det.detectMarkers(img)
        assert ids is not None and int(ids.ravel()[0]) == mid, face
        # corners, back in mm, against the design map (markers flush with the face: offset 0)
        uv = c[0].reshape(4, 2) + 0.5
        got = np.stack([uv[:, 0] / px_per_mm - size / px_per_mm / 2, size / px_per_mm / 2 - uv[:, 1] / px_per_mm],
                       axis=1)
        want = (dmap.corners_m[mid] * 1000 - c0) @ T[:3, :2]
        assert np.max(np.linalg.norm(got - want, axis=1)) < 0.1, (face, got, want)
        assert np.allclose((dmap.corners_m[mid] * 1000 - c0) @ n, 0.0, atol=1e-6)


def test_default_design_writes_no_3mf_and_keeps_pockets(tmp_path):
    # the flag off changes nothing: see test_design_output for the pockets themselves
    cfg = DesignConfig(edge_mm=80.0, marker_mm=62.0, bed_mm=(300.0, 300.0, 300.0)).validate()
    out = tmp_path / "d"
    run_design(cfg, out, quiet=True)
    assert not list(out.rglob("*.3mf"))
    assert cfg.marker_offset_mm == pytest.approx(-0.4)


def test_module_too_small_for_the_nozzle():
    with pytest.raises(UserError, match="three 0.8 mm nozzle widths"):
        DesignConfig(print_markers=True, nozzle_mm=0.8, edge_mm=60.0, marker_mm=18.0).validate()
    res = subprocess.run([sys.executable, "-m", "estimator.main", "design", "--print-markers", "--nozzle-mm", "5",
                          "--out", "/tmp/ram-never-written"], capture_output=True, text=True)
    assert res.returncode == 2 and "nozzle" in res.stderr and "Traceback" not in res.stderr
