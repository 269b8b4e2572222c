"""The printable ChArUco board: one exact-scale PDF page, centred, with the 100 mm check bar."""

from __future__ import annotations

from pathlib import Path

from ramdesign.errors import UserError

from mapper.calibration.board import BoardConfig


def write_board_pdf(cfg: BoardConfig, path: Path, paper_mm: tuple[float, float]) -> None:
    """The board at exact scale, centred on the page (landscape if it fits better), with a check bar."""
    from reportlab.pdfgen import canvas

    from ramdesign.marker_image import marker_cells
    from ramdesign.sheets import MM, draw_check_bar, draw_marker_cells

    bw, bh = cfg.squares_x * cfg.square_mm, cfg.squares_y * cfg.square_mm
    pw, ph = paper_mm
    if (bw > bh) != (pw > ph):
        pw, ph = ph, pw
    margin = 10.0
    if bw > pw - 2 * margin or bh > ph - 2 * margin - 20:
        raise UserError(f"the {bw:g} x {bh:g} mm board does not fit on the paper: use fewer or smaller squares "
                        "(or, for a board printed already, ram board --describe)")
    c = canvas.Canvas(str(path), pagesize=(pw * MM, ph * MM), invariant=1)
    c.setViewerPreference("PrintScaling", "None")
    c.setTitle("ChArUco calibration board")
    x0 = (pw - bw) / 2.0
    y_top = ph - margin - (ph - 2 * margin - 20 - bh) / 2.0
    black = cfg.black_squares()
    c.setFillGray(0.0)
    p = c.beginPath()
    for r in range(cfg.squares_y):
        for q in range(cfg.squares_x):
            if black[r, q]:
                p.rect((x0 + q * cfg.square_mm) * MM, (y_top - (r + 1) * cfg.square_mm) * MM,
                       cfg.square_mm * MM, cfg.square_mm * MM)
    c.drawPath(p, stroke=0, fill=1)
    d = cfg.dict_info
    for mid, corners in cfg.markers():
        tl = corners[0] * 1000.0                      # board mm, y down
        module = cfg.marker_mm / d.modules
        draw_marker_cells(c, marker_cells(d, mid), x0 + tl[0], y_top - tl[1] - cfg.marker_mm, module)
    c.setFont("Helvetica", 8)
    c.drawString(margin * MM, (ph - margin + 2) * MM,
                 f"ChArUco {cfg.squares_x}x{cfg.squares_y}, squares {cfg.square_mm:g} mm, markers {cfg.marker_mm:g} mm, "
                 f"{d.cv_name}{', legacy pattern' if cfg.legacy_pattern else ''}. Glue it flat to a rigid board.")
    draw_check_bar(c, pw)
    c.showPage()
    c.save()
