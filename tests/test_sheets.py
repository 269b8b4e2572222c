"""The face sheets PDF, rendered to pixels by poppler and read back with cv2.aruco: ids, size, orientation."""

import re
import shutil
import subprocess

import numpy as np
import pytest

from ramdesign.sheets import write_face_sheets

pytestmark = pytest.mark.slow   # builds CAD, renders video or PDFs

DPI = 300


@pytest.fixture(scope="module", params=["default", "alt"])
def rendered(request, tmp_path_factory):
    from conftest import ALT
    from ramdesign.config import DesignConfig

    cfg = (DesignConfig() if request.param == "default" else DesignConfig(**ALT)).validate()
    tmp = tmp_path_factory.mktemp(f"sheets-{request.param}")
    pdf = tmp / "faces.pdf"
    pages = write_face_sheets(cfg, pdf)
    assert shutil.which("pdftoppm"), "pdftoppm is missing: run `make test` (it installs poppler-utils)"
    subprocess.run(["pdftoppm", "-r", str(DPI), "-gray", "-png", str(pdf), str(tmp / "page")], check=True)
    pngs = sorted(tmp.glob("page-*.png"))
    assert len(pngs) == pages
    return cfg, pdf, pngs


def _detect(cfg, png):
    import cv2

    img = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(cfg.dict_info.cv_dictionary(), params)
    corners, ids, _ = det.detectMarkers(img)
    return img, [] if ids is None else list(zip(ids.ravel().tolist(), [c.reshape(4, 2) for c in corners]))


def test_every_id_prints_at_exact_size_and_upright(rendered):
    cfg, _, pngs = rendered
    found = {}
    for png in pngs[1:]:       # page 1 is the assembly map
        _, dets = _detect(cfg, png)
        for mid, c in dets:
            assert mid not in found, f"id {mid} printed twice"
            found[mid] = c
    assert sorted(found) == sorted(cfg.marker_ids().values())
    for mid, c in found.items():
        side_px = np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)
        side_mm = side_px * 25.4 / DPI
        assert np.all(np.abs(side_mm / cfg.marker_mm - 1.0) < 0.002), (mid, side_mm)
        # printed upright: corner 0 (top-left) is up and left on the page
        assert c[0, 0] < c[1, 0] and c[0, 1] < c[3, 1], mid


def test_quiet_zone_is_white_and_crop_marks_are_outside_it(rendered):
    cfg, _, pngs = rendered
    img, dets = _detect(cfg, pngs[1])
    px_per_mm = DPI / 25.4
    for _, c in dets:
        lo, hi = c.min(axis=0), c.max(axis=0)
        pad = cfg.quiet_mm * px_per_mm
        # the ring between the marker and the tile edge holds no ink
        yy, xx = np.mgrid[0:img.shape[0], 0:img.shape[1]]
        in_tile = (xx > lo[0] - pad + 2) & (xx < hi[0] + pad - 2) & (yy > lo[1] - pad + 2) & (yy < hi[1] + pad - 2)
        in_marker = (xx > lo[0] - 2) & (xx < hi[0] + 2) & (yy > lo[1] - 2) & (yy < hi[1] + 2)
        assert img[in_tile & ~in_marker].min() > 200
        # ink (crop marks) exists just outside the tile's corners
        cx, cy = int(lo[0] - pad), int(lo[1] - pad)
        window = img[cy - int(8 * px_per_mm):cy, cx - int(8 * px_per_mm):cx + 2]
        assert window.min() < 100


def test_pdf_asks_for_no_scaling_and_has_the_paper_size(rendered):
    cfg, pdf, _ = rendered
    assert b"/PrintScaling /None" in pdf.read_bytes()
    info = subprocess.run(["pdfinfo", str(pdf)], capture_output=True, text=True, check=True).stdout
    w_pt, h_pt = map(float, re.search(r"Page size:\s+([\d.]+) x ([\d.]+) pts", info).groups())
    assert w_pt * 25.4 / 72 == pytest.approx(cfg.paper_mm[0], abs=0.05)
    assert h_pt * 25.4 / 72 == pytest.approx(cfg.paper_mm[1], abs=0.05)


def test_check_bar_is_100_mm(rendered):
    cfg, _, pngs = rendered
    import cv2

    img = cv2.imread(str(pngs[1]), cv2.IMREAD_GRAYSCALE)
    # the bar is the longest horizontal dark run in the lowest 30 mm of the page
    band = img[-int(30 * DPI / 25.4):] < 128
    best = 0
    for row in band:
        idx = np.flatnonzero(row)
        if len(idx):
            runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
            best = max(best, max(len(r) for r in runs))
    assert best * 25.4 / DPI == pytest.approx(100.0, abs=0.3)
