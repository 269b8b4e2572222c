"""``ram simulate`` arguments (parsing imports nothing heavy)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = """Render a synthetic video of the target with exact ground truth.

Writes into --out: video.avi (MJPG), camera.yml, truth.json (the as-built marker corners in the RAM frame,
meters, and per frame T_cam_ram and the exact corners of every fully visible marker), truth_map.yml (the
as-built map in ArUco format) and preview.png.

Trajectories: orbit (a loop round the static target at 0.45-0.9 m, elevations 10-75 degrees, as a mapping
video), stations (the target static at --stations poses 1.15-1.91 m away, frames split evenly), handheld
(a shakier, blurrier orbit). Without --camera, the thesis's 1280x720 webcam."""


def _pair(text: str) -> tuple[float, float]:
    try:
        a, b = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected MIN,MAX, got {text!r}") from None
    return a, b


MAP_HELP = """Measure the fabricated target from a video (or images) of it: ArUco MarkerMap YAML (meters).

Detects the markers in every frame and refines each marker's corners from the outer and inner edges of its
black border stripe (unbiased under a camera's tone curve; markers it cannot refine take part with OpenCV's
corners at a larger noise), builds the initial map from the pose quiver (IPPE, spanning tree, rotation and
translation averaging) and refines markers and frames by sparse bundle adjustment, weighted by each corner's
uncertainty. With --intrinsics auto the camera is refined too when frames held back from the fit confirm it.
Writes OUT (the map), OUT.json (frames used, what was detected and refined, per-marker residuals, 1-sigma
corner uncertainty, as-built deviations with --design), OUT_camera.yml when the camera was refined, and with
--report a folder of pictures and report.pdf."""


def _squares(text: str) -> tuple[int, int]:
    try:
        a, b = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS such as 7x5, got {text!r}") from None
    return a, b


def register(sub) -> None:
    p = sub.add_parser("board", help="write a printable ChArUco calibration board",
                       description="Write board.pdf (exact scale, PrintScaling None, 100 mm check bar) and board.yml.")
    p.add_argument("--squares", type=_squares, default=(7, 5), help="COLSxROWS chessboard squares (default 7x5)")
    p.add_argument("--square-mm", type=float, default=30.0, help="chessboard square side, mm")
    p.add_argument("--marker-mm", type=float, default=22.0, help="marker side inside a white square, mm")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="marker dictionary")
    p.add_argument("--legacy-pattern", action="store_true", help="OpenCV < 4.6 layout (even row counts)")
    p.add_argument("--invert", action="store_true", help="the board is (to be) printed white on black")
    p.add_argument("--describe", action="store_true",
                   help="a board that exists already (printed by another tool, any size): write board.yml only")
    p.add_argument("--paper", default="A4", type=str.upper, choices=["A4", "LETTER"], help="paper of board.pdf")
    p.add_argument("--out", type=Path, required=True, help="folder to write board.pdf and board.yml into")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    p.set_defaults(run=run_board)

    p = sub.add_parser("calibrate", help="calibrate the camera from views of a ChArUco board",
                       description="Calibrate a camera from a video, folder or glob of ChArUco board views. "
                                   "Writes OUT (OpenCV camera file) and OUT.json (RMS, standard deviations, "
                                   "per-view errors, views used, warnings).")
    p.add_argument("input", help="video file, folder of images (natural order) or glob of the board")
    p.add_argument("--board", type=Path, help="board.yml written by ram board (or ram board --describe)")
    p.add_argument("--squares", type=_squares, help="COLSxROWS, instead of --board")
    p.add_argument("--square-mm", type=float, help="with --squares: chessboard square side, mm")
    p.add_argument("--marker-mm", type=float, help="with --squares: marker side, mm")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="with --squares: marker dictionary")
    p.add_argument("--legacy-pattern", action="store_true", help="with --squares: OpenCV < 4.6 layout")
    p.add_argument("--invert", action="store_true", help="the board is printed white on black (board.yml can say so)")
    p.add_argument("--flip", action="store_true", help="the video is mirrored left-right")
    p.add_argument("--max-views", type=int, default=60, help="diverse views chosen from a long video (default 60)")
    p.add_argument("--report", type=Path, help="folder for coverage.png and calibration.pdf (the camera's figures)")
    p.add_argument("--out", type=Path, required=True, help="camera file to write (.yml, OpenCV's format)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.set_defaults(run=run_calibrate)

    p = sub.add_parser("detect", help="every frame's detected and refined marker corners, as JSON",
                       description="Detect the markers in every frame of a video (folder of images, glob) and "
                                   "refine their corners; write them as JSON for other tools: per frame and marker "
                                   "the four corners (px, TL TR BR BL, OpenCV's pixel convention), whether they "
                                   "were refined, and their standard deviation.")
    p.add_argument("input", help="video file, folder of images (natural order) or glob")
    p.add_argument("--camera", type=Path, required=True, help="OpenCV camera file of the camera that filmed it")
    p.add_argument("--dictionary", default="ARUCO_MIP_36h12", help="marker dictionary (default ARUCO_MIP_36h12)")
    p.add_argument("--no-refine", action="store_true", help="OpenCV's corners only (no edge refinement)")
    p.add_argument("--workers", type=int, help="detection threads (default: all cores)")
    p.add_argument("--out", type=Path, required=True, help="JSON file to write")
    p.add_argument("--force", action="store_true", help="overwrite --out")
    p.add_argument("--quiet", action="store_true", help="no progress or summary")
    p.set_defaults(run=run_detect)

    p = sub.add_parser("map", help="measure the target's marker map from a video", description=MAP_HELP)
    p.add_argument("input", help="video file, folder of images (natural order) or glob")
    p.add_argument("--camera", type=Path, required=True, help="OpenCV camera file of the camera that filmed it")
    p.add_argument("--marker-mm", type=float, help="printed marker side in mm, border included (default: from --design)")
    p.add_argument("--dictionary", default="ARUCO_MIP_36h12", help="marker dictionary")
    p.add_argument("--design", type=Path, help="design.yml: express the map in the RAM frame, report deviations")
    p.add_argument("--intrinsics", default="auto", choices=["auto", "fixed", "refine"],
                   help="refine the camera's intrinsics too: auto (default) when frames held back from the fit "
                        "reproject better with them refined, then OUT_camera.yml is written; fixed; refine")
    p.add_argument("--refine-intrinsics", action="store_const", dest="intrinsics", const="refine",
                   help="the same as --intrinsics refine")
    p.add_argument("--no-refine", action="store_true",
                   help="OpenCV's corners for every marker instead of the edge refinement (a baseline; much less "
                        "accurate)")
    p.add_argument("--report", type=Path, help="folder for the pictures and report.pdf")
    p.add_argument("--workers", type=int, help="detection threads (default: all cores)")
    p.add_argument("--out", type=Path, required=True, help="map file to write (.yml)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary lines")
    p.add_argument("--verbose", action="store_true", help="print the bundle adjustment's iterations")
    p.set_defaults(run=run_map)

    p = sub.add_parser("simulate", help="render a synthetic video with exact ground truth", description=HELP)
    p.add_argument("--design", type=Path, required=True, help="design.yml written by ram design (design.json beside it)")
    p.add_argument("--camera", type=Path, help="OpenCV camera file (default: the thesis's webcam)")
    p.add_argument("--trajectory", default="orbit", choices=["orbit", "stations", "handheld"],
                   help="how the camera moves (see above)")
    p.add_argument("--frames", type=int, default=None, help="frames in all (default: orbit/handheld 450, stations 30 each)")
    p.add_argument("--stations", type=int, default=5, help="number of stations (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise, the path and a random camera")
    p.add_argument("--target-seed", type=int,
                   help="seed of the as-built target (default: --seed); equal values film the same target twice")
    p.add_argument("--as-built-mm", type=float, default=0.8, help="RMS sticker offset, mm (default 0.8)")
    p.add_argument("--as-built-deg", type=float, default=0.8,
                   help="RMS sticker turn, degrees; pocket tilt is half of it (default 0.8)")
    p.add_argument("--print-scale", type=float, default=1.0, help="scale of the printed body (default 1)")
    p.add_argument("--distance-m", type=_pair, help="camera distance range MIN,MAX in meters")
    p.add_argument("--noise-sigma-dn", type=float, default=2.0, help="read noise sigma, grey levels (default 2)")
    p.add_argument("--blur-px", type=_pair, default=(0.4, 1.0), help="optical blur sigma range MIN,MAX (default 0.4,1.0)")
    p.add_argument("--blur-subpixels", type=int, default=3,
                   help="the blur is applied on N x N sub-pixels before each pixel integrates the light, as a lens "
                        "does (default 3; 1: on whole pixels, the faster, older model)")
    p.add_argument("--exposure-fraction", type=float, default=0.0,
                   help="motion blur: shutter-open share of the frame interval (default 0; handheld 0.15)")
    p.add_argument("--occluder-prob", type=float, default=0.0, help="probability of an occluder per frame (default 0)")
    p.add_argument("--camera-profile", default="webcam", choices=["linear", "webcam", "phone", "filmic", "random"],
                   help="the camera's processing after the sensor: tone curve, Bayer demosaicing, sharpening, "
                        "compression (default webcam; linear: the bare linear sensor; random: drawn from --seed)")
    p.add_argument("--jpeg-quality", type=int, help="MJPEG quality (default: the profile's)")
    p.add_argument("--h264-crf", type=int,
                   help="write H.264 (video.mp4, libx264) at this constant rate factor instead of MJPEG, as "
                        "phones and many webcams record: 18 near-lossless, 23 x264's default, 28 a low bitrate")
    p.add_argument("--rolling-shutter-ms", type=float,
                   help="row readout time top to bottom, ms (default: the profile's, 0: a global shutter)")
    p.add_argument("--out", type=Path, required=True, help="folder to write")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.set_defaults(run=run)


def run_board(args) -> int:
    from mapper.calibration.board import BoardConfig
    from mapper.calibration.calibrate_cmd import run_board as work

    cfg = BoardConfig(args.squares[0], args.squares[1], args.square_mm, args.marker_mm, args.dictionary,
                      args.legacy_pattern, args.invert)
    work(cfg, args.paper, args.out, force=args.force, quiet=args.quiet, describe=args.describe)
    return 0


def run_calibrate(args) -> int:
    from ramdesign.errors import UserError

    from mapper.calibration.board import BoardConfig
    from mapper.calibration.calibrate_cmd import run_calibrate as work

    if args.board is not None:
        board = BoardConfig.load(args.board)
    elif args.squares and args.square_mm and args.marker_mm:
        board = BoardConfig(args.squares[0], args.squares[1], args.square_mm, args.marker_mm, args.dictionary,
                            args.legacy_pattern, args.invert)
    else:
        raise UserError("give --board board.yml, or --squares, --square-mm and --marker-mm")
    work(args.input, board, args.out, invert=args.invert or board.inverted, flip=args.flip, report=args.report,
         max_views=args.max_views, force=args.force, quiet=args.quiet)
    return 0


def run_detect(args) -> int:
    from mapper.detection.detect_cmd import run_detect as work

    work(args.input, args.camera, args.dictionary, args.out, refine=not args.no_refine, force=args.force,
         quiet=args.quiet, workers=args.workers)
    return 0


def run_map(args) -> int:
    from mapper.solve.map_cmd import run_map as work

    work(args.input, args.camera, args.marker_mm, args.dictionary, out=args.out, design=args.design,
         intrinsics=args.intrinsics, report=args.report, force=args.force, quiet=args.quiet,
         verbose=args.verbose, workers=args.workers, refine=not args.no_refine)
    return 0


def run(args) -> int:
    from mapper.sim.simulate import SimConfig
    from mapper.sim.simulate_cmd import run_simulate

    cfg = SimConfig(trajectory=args.trajectory, frames=args.frames, seed=args.seed, target_seed=args.target_seed,
                    as_built_mm=args.as_built_mm,
                    as_built_deg=args.as_built_deg, print_scale=args.print_scale, distance_m=args.distance_m,
                    n_stations=args.stations, noise_sigma_dn=args.noise_sigma_dn, blur_px=tuple(args.blur_px),
                    blur_subpixels=args.blur_subpixels,
                    exposure_fraction=args.exposure_fraction, occluder_prob=args.occluder_prob, camera_profile=args.camera_profile,
                    jpeg_quality=args.jpeg_quality, h264_crf=args.h264_crf,
                    rolling_shutter_ms=args.rolling_shutter_ms)
    run_simulate(args.design, args.camera, cfg, args.out, force=args.force, quiet=args.quiet)
    return 0
