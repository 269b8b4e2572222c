"""The printable face sheets (PDF, exact scale): one tile per marker face, plus an assembly map page.

Markers are vector paths (one filled path per marker, so no hairline seams between cells) on pages that ask
the viewer not to scale (``PrintScaling None``). Crop marks stand outside the tile corners, far from the white
quiet zone; labels and the orientation arrow sit in the side margin; every page has a 100 mm check bar.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import DesignConfig
from .geometry import MARKER_FACES
from .marker_image import ink_runs, marker_cells

MM = 72.0 / 25.4   # PDF points per millimetre
PAGE_MARGIN_MM = 10.0
CROP_GAP_MM = 2.0
CROP_LEN_MM = 5.0
CHECK_BAR_MM = 100.0
CHECK_BLOCK_MM = 14.0


def face_description(face: str) -> tuple[str, str]:
    """(where the face is, which way its marker's top edge points) in words."""
    if face == "TOP":
        return "top square", "towards face U000 (RAM +x)"
    az = int(face[1:])
    if face.startswith("U"):
        return f"upper ring, facing azimuth {az} deg", "towards the TOP face"
    return f"equatorial band, facing azimuth {az} deg", "up, away from the base"


def tiles_per_page(cfg: DesignConfig) -> int:
    w, h = cfg.paper_mm
    block = cfg.tile_mm + 2 * (CROP_GAP_MM + CROP_LEN_MM)
    usable = h - 2 * PAGE_MARGIN_MM - CHECK_BLOCK_MM
    return max(1, min(3, int(usable // block)))


def tile_origins_mm(cfg: DesignConfig) -> list[tuple[float, float]]:
    """Lower-left corners (mm from the page's lower-left) of the tiles on one page, top first."""
    w, h = cfg.paper_mm
    n = tiles_per_page(cfg)
    block = cfg.tile_mm + 2 * (CROP_GAP_MM + CROP_LEN_MM)
    top = h - PAGE_MARGIN_MM
    x0 = (w - cfg.tile_mm) / 2.0
    return [(x0, top - (k + 1) * block + CROP_GAP_MM + CROP_LEN_MM) for k in range(n)]


def _check_bar(c, cfg: DesignConfig) -> None:
    draw_check_bar(c, cfg.paper_mm[0])


def draw_check_bar(c, page_w_mm: float) -> None:
    """The 100 mm scale check bar with its instruction, at the foot of a page ``page_w_mm`` wide."""
    w = page_w_mm
    x0 = (w - CHECK_BAR_MM) / 2.0
    y = PAGE_MARGIN_MM + 4.0
    c.setLineWidth(0.5)
    c.line(x0 * MM, y * MM, (x0 + CHECK_BAR_MM) * MM, y * MM)
    for k in range(11):
        t = 3.0 if k in (0, 10) else 1.5
        c.line((x0 + 10 * k) * MM, (y - t) * MM, (x0 + 10 * k) * MM, (y + t) * MM)
    c.setFont("Helvetica", 7)
    c.drawCentredString(w / 2 * MM, (y + 4.0) * MM,
                        "Check before cutting: this bar must measure exactly 100 mm. If not, print again at "
                        "'actual size' (no scaling).")


def draw_marker_cells(c, cells: np.ndarray, x0_mm: float, y0_mm: float, module_mm: float) -> None:
    """Ink cells (True) of a marker as one filled vector path; (x0, y0) its lower-left corner, mm."""
    p = c.beginPath()
    m = cells.shape[0]
    for r, start, end in ink_runs(cells):
        # row r counts from the top; PDF y grows upwards
        p.rect((x0_mm + start * module_mm) * MM, (y0_mm + (m - 1 - r) * module_mm) * MM,
               (end - start) * module_mm * MM, module_mm * MM)
    c.setFillGray(0.0)
    c.drawPath(p, stroke=0, fill=1)


def _crop_marks(c, x0: float, y0: float, side: float) -> None:
    c.setLineWidth(0.3)
    g, L = CROP_GAP_MM, CROP_LEN_MM
    for cx, sx in ((x0, -1), (x0 + side, 1)):
        for cy, sy in ((y0, -1), (y0 + side, 1)):
            c.line((cx + sx * g) * MM, cy * MM, (cx + sx * (g + L)) * MM, cy * MM)
            c.line(cx * MM, (cy + sy * g) * MM, cx * MM, (cy + sy * (g + L)) * MM)


def _arrow(c, x: float, y: float, length: float) -> None:
    c.setLineWidth(0.8)
    c.line(x * MM, y * MM, x * MM, (y + length) * MM)
    p = c.beginPath()
    p.moveTo((x - 2) * MM, (y + length - 3) * MM)
    p.lineTo(x * MM, (y + length) * MM)
    p.lineTo((x + 2) * MM, (y + length - 3) * MM)
    c.drawPath(p, stroke=1, fill=0)


def _tile(c, cfg: DesignConfig, face: str, marker_id: int, x0: float, y0: float) -> None:
    d = cfg.dict_info
    off = cfg.quiet_mm
    draw_marker_cells(c, marker_cells(d, marker_id), x0 + off, y0 + off, cfg.module_mm)
    _crop_marks(c, x0, y0, cfg.tile_mm)
    where, up = face_description(face)
    lx = x0 - CROP_GAP_MM - CROP_LEN_MM - 3.0
    c.setFillGray(0.0)
    c.setFont("Helvetica-Bold", 11)
    c.drawRightString(lx * MM, (y0 + cfg.tile_mm - 6) * MM, f"id {marker_id}")
    c.setFont("Helvetica", 8)
    c.drawRightString(lx * MM, (y0 + cfg.tile_mm - 11) * MM, f"face {face}")
    c.drawRightString(lx * MM, (y0 + cfg.tile_mm - 15) * MM, where)
    c.drawRightString(lx * MM, (y0 + 22) * MM, "this edge up:")
    c.drawRightString(lx * MM, (y0 + 18) * MM, up)
    _arrow(c, lx - 4.0, y0 + 26.0, 14.0)
    c.setFont("Helvetica", 6)
    c.drawRightString(lx * MM, (y0 + 4) * MM, f"tile {cfg.tile_mm:g} mm, marker {cfg.marker_mm:g} mm")


def _plan_polygons(cfg: DesignConfig):
    """Plan-view (from above) polygons of TOP, U and T faces, and the E band unrolled: [(name, (n,2) mm)]."""
    g = cfg.geometry
    out = []
    for f in g.faces:
        if f.name == "TOP" or f.name[0] in "UT":
            out.append((f.name, f.vertices_mm[:, :2].copy()))
    return out


def _assembly_page(c, cfg: DesignConfig) -> None:
    w, h = cfg.paper_mm
    ids = cfg.marker_ids()
    c.setFont("Helvetica-Bold", 14)
    c.drawString(PAGE_MARGIN_MM * MM, (h - PAGE_MARGIN_MM - 5) * MM, "RAM face sheets: assembly map")
    c.setFont("Helvetica", 8)
    lines = [f"edge {cfg.edge_mm:g} mm, marker {cfg.marker_mm:g} mm, dictionary {cfg.dict_info.file_name}, "
             f"ids {cfg.first_id}..{cfg.first_id + len(MARKER_FACES) - 1}",
             "1. Measure the 100 mm check bar on every page before cutting.",
             "2. Cut each tile on the crop marks; it fits the face's pocket exactly.",
             "3. Stick each id on its face below, its top edge the way the arrow points.",
             "Arrows show each marker's top edge (its TL-TR side). RAM +x points through face E000;",
             "the flange's dowel hole also lies on +x."]
    for k, t in enumerate(lines):
        c.drawString(PAGE_MARGIN_MM * MM, (h - PAGE_MARGIN_MM - 12 - 4.5 * k) * MM, t)
    # Plan view, scaled to fit the top half of the page.
    polys = _plan_polygons(cfg)
    allp = np.vstack([p for _, p in polys])
    span = np.ptp(allp, axis=0).max()
    scale = min(w - 2 * PAGE_MARGIN_MM, 110.0) / span
    cx, cy = w / 2.0, h - PAGE_MARGIN_MM - 45 - 0.5 * span * scale
    c.setFont("Helvetica-Bold", 9)
    c.drawCentredString(cx * MM, (cy + 0.5 * span * scale + 4) * MM, "seen from above")
    for name, p in polys:
        q = p * scale + [cx, cy]
        path = c.beginPath()
        path.moveTo(*(q[0] * MM))
        for v in q[1:]:
            path.lineTo(*(v * MM))
        path.close()
        c.setFillGray(0.92 if name[0] == "T" and name != "TOP" else 1.0)
        c.setLineWidth(0.6)
        c.drawPath(path, stroke=1, fill=1)
        ctr = q.mean(axis=0)
        c.setFillGray(0.0)
        if name in ids:
            c.setFont("Helvetica-Bold", 8)
            c.drawCentredString(ctr[0] * MM, (ctr[1] - 1) * MM, f"id {ids[name]}")
            c.setFont("Helvetica", 6)
            c.drawCentredString(ctr[0] * MM, (ctr[1] - 4) * MM, name)
            # arrow: TOP points to +x; U faces point towards the centre (the TOP face)
            d = np.array([1.0, 0.0]) if name == "TOP" else -(ctr - [cx, cy]) / np.linalg.norm(ctr - [cx, cy])
            a0, a1 = ctr + d * 2.5, ctr + d * 7.0
            c.setLineWidth(0.6)
            c.line(a0[0] * MM, a0[1] * MM, a1[0] * MM, a1[1] * MM)
            n = np.array([-d[1], d[0]])
            for sgn in (-1, 1):
                t = a1 - d * 2.0 + sgn * n * 1.2
                c.line(a1[0] * MM, a1[1] * MM, t[0] * MM, t[1] * MM)
    # axes
    ox, oy = cx - 0.5 * span * scale, cy - 0.5 * span * scale - 6
    c.setLineWidth(0.6)
    c.line(ox * MM, oy * MM, (ox + 10) * MM, oy * MM)
    c.line(ox * MM, oy * MM, ox * MM, (oy + 10) * MM)
    c.setFont("Helvetica", 7)
    c.drawString((ox + 11) * MM, (oy - 1) * MM, "+x")
    c.drawString((ox - 1) * MM, (oy + 11) * MM, "+y")
    # Equatorial band, unrolled as seen from outside, going round from azimuth 0 towards +y.
    eq = [f for f in MARKER_FACES if f.startswith("E")]
    cell = min((w - 2 * PAGE_MARGIN_MM) / len(eq), 22.0)
    bx = (w - cell * len(eq)) / 2.0
    by = oy - 16 - cell
    c.setFont("Helvetica-Bold", 9)
    c.drawCentredString(w / 2 * MM, (by + cell + 3) * MM, "equatorial band, seen from outside, base at the bottom")
    for k, name in enumerate(eq):
        x = bx + k * cell
        c.setFillGray(1.0)
        c.rect(x * MM, by * MM, cell * MM, cell * MM, stroke=1, fill=0)
        c.setFillGray(0.0)
        c.setFont("Helvetica-Bold", 8)
        c.drawCentredString((x + cell / 2) * MM, (by + cell / 2 - 1) * MM, f"id {ids[name]}")
        c.setFont("Helvetica", 6)
        c.drawCentredString((x + cell / 2) * MM, (by + cell / 2 - 4) * MM, name)
        _arrow(c, x + cell / 2, by + cell / 2 + 1.5, 6.0)
    _check_bar(c, cfg)


def write_face_sheets(cfg: DesignConfig, path: Path) -> int:
    """Write the PDF to ``path`` (a staging path); return the number of pages."""
    from reportlab.pdfgen import canvas

    w, h = cfg.paper_mm
    c = canvas.Canvas(str(path), pagesize=(w * MM, h * MM), invariant=1)
    c.setViewerPreference("PrintScaling", "None")
    c.setTitle("RAM face sheets")
    c.setAuthor("RAM toolkit")
    pages = 1
    _assembly_page(c, cfg)
    c.showPage()
    slots = tile_origins_mm(cfg)
    ids = cfg.marker_ids()
    for k, face in enumerate(MARKER_FACES):
        x0, y0 = slots[k % len(slots)]
        _tile(c, cfg, face, ids[face], x0, y0)
        if k % len(slots) == len(slots) - 1 or k == len(MARKER_FACES) - 1:
            _check_bar(c, cfg)
            c.showPage()
            pages += 1
    c.save()
    return pages
