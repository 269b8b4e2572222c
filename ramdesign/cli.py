"""``ram design`` arguments. Parsing imports nothing heavy; the work is imported only when the command runs."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = """Design a RAM target: CAD (STEP/STL), bed-sized printable parts, exact-scale face sheets (PDF),
the as-designed marker map (ArUco MarkerMap YAML), a preview picture and simulation assets.

Writes into --out: ram.step, ram.stl, parts/*.stl + parts/README.md, faces.pdf, design.yml, design.json,
preview.png, ram.glb and ram.obj (+ material.mtl and texture: the markers textured where the design map puts
them) and mujoco/ram.xml (a MuJoCo body with the shell's mass and inertia); with --print-markers also
ram_2color.3mf and parts/*.3mf. All sizes in millimetres; the map file is in meters (as ArUco's)."""


def _bed(text: str) -> tuple[float, float, float]:
    try:
        parts = tuple(float(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WxDxH in mm, such as 250x210x210, got {text!r}") from None
    if len(parts) != 3:
        raise argparse.ArgumentTypeError(f"expected three sizes WxDxH in mm, such as 250x210x210, got {text!r}")
    return parts


def register(sub) -> None:
    p = sub.add_parser("design", help="design the target: CAD, parts, face sheets, design map",
                       description=HELP)
    p.add_argument("--edge-mm", type=float, default=110.0, help="edge length of the body (default 110)")
    p.add_argument("--marker-mm", type=float, default=88.0, help="printed marker side, border included (default 88)")
    p.add_argument("--dictionary", default="ARUCO_MIP_36h12",
                   help="marker dictionary: OpenCV name (DICT_6X6_250) or ArUco name (default ARUCO_MIP_36h12)")
    p.add_argument("--first-id", type=int, default=0, help="id of the TOP face's marker; the others follow (default 0)")
    p.add_argument("--paper", default="A4", type=str.upper, choices=["A4", "LETTER"], help="sheet size (default A4)")
    p.add_argument("--wall-mm", type=float, default=4.0, help="shell wall thickness (default 4)")
    p.add_argument("--base-mm", type=float, default=8.0, help="base plate thickness, flange side (default 8)")
    p.add_argument("--pocket-depth-mm", type=float, default=0.5,
                   help="depth of the sticker pocket in each square face (default 0.5)")
    p.add_argument("--pocket-rim-mm", type=float, default=1.5,
                   help="material between a pocket and its face's edges; the tile is edge - 2 rims (default 1.5)")
    p.add_argument("--pin-mm", type=float, default=3.0, help="diameter of the seam dowel pins (default 3)")
    p.add_argument("--sticker-mm", type=float, default=0.1,
                   help="printed tile thickness; the map puts markers on the tile surface in the 0.5 mm pocket (default 0.1)")
    p.add_argument("--bed-mm", type=_bed, default=(250.0, 210.0, 210.0),
                   help="printer build volume WxDxH (default 250x210x210)")
    p.add_argument("--print-markers", action="store_true",
                   help="markers printed into the faces in a second filament: also writes ram_2color.3mf and "
                        "parts/*.3mf (no sticker pockets)")
    p.add_argument("--nozzle-mm", type=float, default=0.4, help="with --print-markers: nozzle width (default 0.4)")
    p.add_argument("--out", type=Path, required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="replace an existing non-empty --out")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    p.set_defaults(run=run)


def run(args) -> int:
    from .config import DesignConfig
    from .design_cmd import run_design

    cfg = DesignConfig(edge_mm=args.edge_mm, marker_mm=args.marker_mm, dictionary=args.dictionary,
                       first_id=args.first_id, paper=args.paper, wall_mm=args.wall_mm, base_mm=args.base_mm,
                       pocket_depth_mm=args.pocket_depth_mm, pocket_rim_mm=args.pocket_rim_mm, pin_mm=args.pin_mm,
                       sticker_mm=args.sticker_mm, bed_mm=tuple(args.bed_mm), print_markers=args.print_markers,
                       nozzle_mm=args.nozzle_mm)
    run_design(cfg, args.out, force=args.force, quiet=args.quiet)
    return 0
