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


def coverage_figure(cal, size: tuple[int, int]):
    """Where in the image the board's corners were seen (the 3 x 3 grid the coverage warnings use), and
    each view's reprojection error."""
    from ramdesign.report_pages import pyplot

    plt = pyplot()
    W, H = size
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4.2), gridspec_kw={"width_ratios": [W / H, 1.1]})
    c = np.asarray(cal.corners_used)
    a.scatter(c[:, 0], c[:, 1], s=2, color="tab:blue")
    for k in (1, 2):
        a.axvline(W * k / 3, color="0.75", lw=0.8)
        a.axhline(H * k / 3, color="0.75", lw=0.8)
    a.set_xlim(-0.5, W - 0.5)
    a.set_ylim(H - 0.5, -0.5)                        # image rows grow downwards
    a.set_aspect("equal")
    a.set_xlabel("u, px")
    a.set_ylabel("v, px")
    a.set_title(f"where the board's corners were seen: {len(c)} corners in {len(cal.views)} views\n"
                "(every ninth of the image should hold some, the corners too)", fontsize=9)
    errs = np.asarray(cal.per_view_px)
    b.bar(range(len(errs)), errs, color="tab:orange")
    b.axhline(cal.rms_px, color="0.4", lw=0.8, ls="--")
    b.set_xlabel("view (in the order used)")
    b.set_ylabel("reprojection RMS, px")
    b.set_title(f"reprojection error per view; dashed: overall RMS {cal.rms_px:.3f} px\n(a view far above it "
                "is blurred or misdetected)", fontsize=9)
    b.set_xticks(range(len(errs)))
    fig.tight_layout()
    return fig


def _intrinsics_rows(cal) -> list[list[str]]:
    K, d, sd = cal.camera.K, np.ravel(cal.camera.dist), cal.std_intrinsics
    vals = {"fx": K[0, 0], "fy": K[1, 1], "cx": K[0, 2], "cy": K[1, 2]}
    vals.update({n: v for n, v in zip(("k1", "k2", "p1", "p2", "k3"), d)})
    return [[n, f"{v:.5g}", f"{sd[n]:.3g}" if n in sd else "-"] for n, v in vals.items()]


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
            from ramdesign.report_pages import write_report

            with staged_dir(Path(report)) as rtmp:
                write_report(rtmp, "calibration.pdf", [("coverage", coverage_figure(cal, source.size), (
                    "ram calibrate: the camera and where its views fell", ["parameter", "value", "1-sigma"],
                    _intrinsics_rows(cal), f"{len(cal.views)} views, RMS {cal.rms_px:.3f} px; focal lengths "
                                           "and centre in px, distortion unitless (OpenCV's model)."))])
    if not quiet:
        K = cal.camera.K
        print(f"wrote {final_path(out)}: fx {K[0, 0]:.2f} +- {cal.std_intrinsics['fx']:.2f}, fy {K[1, 1]:.2f}, cx {K[0, 2]:.2f}, "
              f"cy {K[1, 2]:.2f}, RMS {cal.rms_px:.3f} px from {len(cal.views)} of {len(views)} views",
              file=sys.stderr)
        for w in cal.warnings:
            print(f"warning: {w}", file=sys.stderr)
    return summary
