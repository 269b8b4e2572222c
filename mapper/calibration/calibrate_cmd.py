"""``ram board`` and ``ram calibrate``: print a ChArUco board, calibrate a camera from views of it."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_dir, check_output_file, final_path, staged_dir, staged_files
from ramdesign.config import PAPER_MM
from ramdesign.errors import UserError
from ramdesign.provenance import provenance

from mapper.calibration.board import BoardConfig
from mapper.calibration.board_pdf import write_board_pdf
from mapper.calibration.calibrate import calibrate_views, choose_views, detect_views
from mapper.detection.video import open_video


def run_board(cfg: BoardConfig, paper: str, out: Path, *, force: bool = False, quiet: bool = False,
              describe: bool = False) -> None:
    """Write board.pdf and board.yml into ``out``; ``describe``: only board.yml, for a board that exists
    already (printed by another tool, of any size), so ``ram calibrate --board`` takes it."""
    cfg.validate()
    check_output_dir(Path(out), force=force)
    with staged_dir(Path(out)) as tmp:
        if not describe:
            write_board_pdf(cfg, tmp / "board.pdf", PAPER_MM[paper.upper()])
        cfg.save(tmp / "board.yml")
    if not quiet:
        what = "board.yml" if describe else "board.pdf (print at actual size, check the 100 mm bar), board.yml"
        print(f"wrote {final_path(out)}/: {what}", file=sys.stderr)


def coverage_picture(cal, size: tuple[int, int]) -> np.ndarray:
    """Where in the image corners were seen (one dot per corner over a 3 x 3 grid), and the per-view error."""
    import cv2

    W, H = size
    s = 900 / W
    img = np.full((int(H * s) + 160, 900, 3), 255, np.uint8)
    for k in (1, 2):
        cv2.line(img, (int(W * s * k / 3), 0), (int(W * s * k / 3), int(H * s)), (200, 200, 200), 1)
        cv2.line(img, (0, int(H * s * k / 3)), (900, int(H * s * k / 3)), (200, 200, 200), 1)
    cv2.rectangle(img, (0, 0), (899, int(H * s) - 1), (0, 0, 0), 1)
    for u, v in cal.corners_used * s:
        cv2.circle(img, (int(u), int(v)), 2, (200, 80, 0), -1, cv2.LINE_AA)
    y0 = int(H * s) + 20
    errs = np.array(cal.per_view_px)
    if len(errs):
        bw = max(1, 880 // len(errs))
        top = max(errs.max(), 1e-6)
        for k, e in enumerate(errs):
            h = int(100 * e / top)
            cv2.rectangle(img, (10 + k * bw, y0 + 110 - h), (10 + k * bw + bw - 1, y0 + 110), (0, 140, 255), -1)
    cv2.putText(img, f"{len(cal.views)} views, RMS {cal.rms_px:.3f} px; bars: per-view RMS (max {errs.max():.3f} px)",
                (10, y0 + 135), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def run_calibrate(input_spec: str, board: BoardConfig, out: Path, *, invert: bool = False, flip: bool = False,
                  report: Path | None = None, max_views: int = 60, force: bool = False, quiet: bool = False) -> dict:
    import cv2

    board.validate()
    if max_views < 4:
        raise UserError(f"--max-views must be at least 4, got {max_views}")
    source = open_video(input_spec)
    out = Path(out)
    check_output_file(out, force=force)
    sidecar = out.with_suffix(".json")
    check_output_file(sidecar, force=force, flag="")
    if report is not None:
        check_output_dir(Path(report), force=force, flag="--report ")
    views, marker_frames = detect_views(source, board, invert=invert, flip=flip, progress=not quiet)
    damaged = source.check_complete()
    if damaged:
        print(damaged, file=sys.stderr, flush=True)
    if not views:
        if marker_frames:
            raise UserError(f"markers of {board.dict_info.cv_name} were seen in {marker_frames} frames but no "
                            f"{board.squares_x}x{board.squares_y} ChArUco corners: check --squares, "
                            "--legacy-pattern and the marker size against the printed board, and --flip for a "
                            "mirrored video (a webcam's preview image)")
        raise UserError(f"no ChArUco board found in {input_spec}: check --dictionary, --invert for a board "
                        "printed white-on-black, and --flip for a mirrored video")
    chosen = choose_views(views, source.size, max_views)
    cal = calibrate_views(chosen, board, source.size)
    summary = {"provenance": provenance(), "input": final_path(input_spec), "board": board.to_yaml().splitlines()[2:], "image_size": list(source.size),
               "rms_px": cal.rms_px, "camera_matrix": cal.camera.K.tolist(),
               "distortion_coefficients": cal.camera.dist.tolist(), "std_dev": cal.std_intrinsics,
               "views_found": len(views), "views_used": cal.views, "views_dropped": cal.views_dropped,
               "per_view_rms_px": dict(zip(map(str, cal.views), cal.per_view_px)), "warnings": cal.warnings}
    with staged_files([out, sidecar]) as (t_cam, t_json):
        cal.camera.save(t_cam)
        t_json.write_text(json.dumps(summary, indent=2) + "\n")
        if report is not None:
            with staged_dir(Path(report)) as rtmp:
                cv2.imwrite(str(rtmp / "coverage.png"), coverage_picture(cal, source.size))
    if not quiet:
        K = cal.camera.K
        print(f"wrote {final_path(out)}: fx {K[0, 0]:.2f} +- {cal.std_intrinsics['fx']:.2f}, fy {K[1, 1]:.2f}, cx {K[0, 2]:.2f}, "
              f"cy {K[1, 2]:.2f}, RMS {cal.rms_px:.3f} px from {len(cal.views)} of {len(views)} views",
              file=sys.stderr)
        for w in cal.warnings:
            print(f"warning: {w}", file=sys.stderr)
    return summary
