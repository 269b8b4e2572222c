"""``ram estimate``, ``ram check``, ``ram handeye``, ``ram export``, ``ram view`` arguments (parsing imports
nothing heavy)."""

from __future__ import annotations

import argparse
from pathlib import Path


def _xyz(text: str) -> tuple[float, float, float]:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z in meters, got {text!r}") from None
    if len(v) != 3:
        raise argparse.ArgumentTypeError(f"expected x,y,z in meters, got {text!r}")
    return v


def register(sub) -> None:
    p = sub.add_parser("estimate", help="track the mapped target: its pose in every frame, as CSV",
                       description="Pose of the mapped target per frame: T_cam_map as (t, q), with reprojection "
                                   "RMS and 1-sigma uncertainty; with --handeye also the TCP in the robot base.")
    p.add_argument("input", help="video, image folder, glob, or a live camera (index or /dev/videoN)")
    p.add_argument("--map", type=Path, required=True, help="marker map (ours, ArUco's or MarkerMapper's)")
    p.add_argument("--camera", type=Path, required=True, help="OpenCV camera file of the camera that filmed it")
    p.add_argument("--out", required=True, help="CSV file, or - to stream rows to stdout")
    p.add_argument("--handeye", type=Path, help="handeye.yml from ram handeye: adds the TCP pose in the base frame")
    p.add_argument("--tcp-offset", type=_xyz, help="TCP in the flange frame, x,y,z meters (default 0,0,0)")
    p.add_argument("--no-refine", action="store_true", help="OpenCV's corners instead of the edge-fit refinement")
    p.add_argument("--tone-curve", action="store_true",
                   help="measure the camera's tone curve from the first frames and undo it before the corner fit "
                        "(experimental: halves the worst static-station error of gamma-encoded webcams, but "
                        "made two simulated cameras with strong JPEG compression worse; docs/benchmarks.md)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames (a live camera's recording; "
                                                  "default: every frame)")
    p.add_argument("--force", action="store_true", help="overwrite an existing --out")
    p.add_argument("--quiet", action="store_true", help="no progress bar, no summary line")
    p.set_defaults(run=run_estimate)

    p = sub.add_parser("check", help="accuracy and repeatability per static station (thesis and ISO 9283)",
                       description="Stations (auto-detected or listed), barycentres, ISO 9283 AP and RP, the "
                                   "thesis's accuracy and repeatability; against --truth when given.")
    p.add_argument("poses", type=Path, help="poses.csv written by ram estimate")
    p.add_argument("--truth", type=Path, help="truth.json from ram simulate")
    p.add_argument("--stations", default="auto", help="auto, or a file of 'first_frame,last_frame' lines")
    p.add_argument("--report", type=Path, help="folder for check.json, check.pdf and the pictures")
    p.add_argument("--occlusion", action="store_true",
                   help="estimate each station again from 1..N of its markers (needs --input, --map, --camera)")
    p.add_argument("--input", help="with --occlusion: the video the poses came from")
    p.add_argument("--map", type=Path, help="the map the poses were tracked with: with --truth, the truth is "
                                            "compared in the map's frame (rigid fit of its corners); with "
                                            "--occlusion, the map to estimate with")
    p.add_argument("--camera", type=Path, help="with --occlusion: the camera file")
    p.add_argument("--force", action="store_true", help="replace an existing --report folder")
    p.add_argument("--quiet", action="store_true", help="print no table")
    p.set_defaults(run=run_check)

    p = sub.add_parser("handeye", help="camera in the robot base and target on the flange",
                       description="Solve T_base_cam and T_flange_ram from ram estimate poses and robot.csv "
                                   "(frame + joint angles in degrees, or the UR TCP pose x,y,z m + rx,ry,rz rad).")
    p.add_argument("--poses", type=Path, required=True, help="poses.csv written by ram estimate")
    p.add_argument("--robot", type=Path, required=True,
                   help="robot.csv: each frame's joint angles (degrees) or UR TCP pose")
    p.add_argument("--model", default="ur5", choices=["ur5", "ur5e"], help="the robot's kinematics")
    p.add_argument("--out", type=Path, required=True, help="handeye.yml to write")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="no summary line")
    p.set_defaults(run=run_handeye)

    p = sub.add_parser("demo", help="the whole workflow on the default target, without hardware",
                       description="Design, simulate, map, estimate and check the default target against a plain "
                                   "OpenCV pipeline; a table on stdout and a report in --out.")
    p.add_argument("--out", type=Path, default=Path("outputs/demo"), help="folder to write")
    p.add_argument("--orbit-frames", type=int, default=150, help="frames of the mapping video")
    p.add_argument("--station-frames", type=int, default=20, help="frames at each of the five stations")
    p.add_argument("--force", action="store_true", help="replace an existing --out folder")
    p.set_defaults(run=run_demo)

    p = sub.add_parser("view", help="the design, a map's deviations, stations or a live pose in 3D, in the browser",
                       description="Serve an interactive 3D page (viser, works offline) of a design.yml or a map "
                                   "from ram map: the target's mesh, each marker as measured with its deviation "
                                   "from the design (exaggeration slider, colour legend) and 2-sigma ellipsoid, "
                                   "the mapping video's cameras, the stations of a poses.csv with their ISO 9283 "
                                   "RP, or the target tracked live. Click a marker for its figures.")
    p.add_argument("map", type=Path, help="map .yml from ram map, or the design.yml from ram design")
    p.add_argument("--design", type=Path, help="design.yml to compare the map with (default: the one the map was "
                                               "made with, recorded in map.json)")
    p.add_argument("--poses", type=Path, help="poses.csv from ram estimate: its stations, in the camera frame")
    p.add_argument("--live", help="track this camera (index or /dev/videoN) or video (played at its frame rate)")
    p.add_argument("--camera", type=Path, help="with --live: that camera's OpenCV camera file")
    p.add_argument("--loop", action="store_true", help="with --live and a video: play it again and again")
    p.add_argument("--port", type=int, default=8080, help="HTTP port (the next free one if taken; 0: any)")
    p.add_argument("--host", default="127.0.0.1", help="address to serve on (0.0.0.0: the whole network)")
    p.add_argument("--no-browser", action="store_true", help="do not open a browser, just print the URL")
    p.add_argument("--quiet", action="store_true", help="print only the URL")
    p.set_defaults(run=run_view)

    p = sub.add_parser("export", help="a marker map for ArUco, OpenCV, JSON or CSV",
                       description="Write a marker map in a format another estimator reads: an ArUco MarkerMap "
                                   "(with ArUco's dictionary file where ArUco has no name for the dictionary), "
                                   "an OpenCV Board FileStorage, JSON or CSV.")
    p.add_argument("map", type=Path, help="the marker map .yml (ram map or ram design wrote it)")
    p.add_argument("--format", required=True, choices=["aruco", "opencv", "json", "csv"], help="what to write")
    p.add_argument("--out", type=Path, required=True, help="the file to write")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    p.add_argument("--quiet", action="store_true", help="do not say what was written")
    p.set_defaults(run=run_export)


def run_demo(args) -> int:
    from .demo_cmd import run_demo as work

    work(args.out, force=args.force, orbit_frames=args.orbit_frames, station_frames=args.station_frames)
    return 0


def run_estimate(args) -> int:
    from .estimate_cmd import run_estimate as work

    work(args.input, args.map, args.camera, args.out, force=args.force, quiet=args.quiet, handeye=args.handeye,
         tcp_offset_m=args.tcp_offset, refine=not args.no_refine, max_frames=args.max_frames,
         tone_curve=args.tone_curve)
    return 0


def run_check(args) -> int:
    from .check_cmd import run_check as work

    work(args.poses, truth=args.truth, stations=args.stations, report=args.report, force=args.force,
         quiet=args.quiet, occlusion=args.occlusion, input_spec=args.input, map_path=args.map, camera_path=args.camera)
    return 0


def run_handeye(args) -> int:
    from .handeye_cmd import run_handeye as work

    work(args.poses, args.robot, args.out, model=args.model, force=args.force, quiet=args.quiet)
    return 0


def run_export(args) -> int:
    from .export import run_export as work

    work(args.map, args.format, args.out, force=args.force, quiet=args.quiet)
    return 0


def run_view(args) -> int:
    from .view.view_cmd import run_view as work

    work(args.map, design=args.design, poses=args.poses, live=args.live, camera=args.camera, port=args.port,
         host=args.host, no_browser=args.no_browser, loop=args.loop, quiet=args.quiet)
    return 0
