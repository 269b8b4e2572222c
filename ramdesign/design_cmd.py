"""``ram design``: write the CAD, the printable parts, the face sheets, the design map and its summary."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .atomic import check_output_dir, final_path, staged_dir
from .config import (FLANGE_BOLT_CLEARANCE_MM, FLANGE_DOWEL_MM, FLANGE_PCD_MM, FLANGE_RECESS_MM,
                     PLA_DENSITY_G_CM3, DesignConfig)
from .geometry import MARKER_FACES, T_ram_face, dihedral_angles_deg


def _say(msg: str, quiet: bool) -> None:
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def faces_in_cells(cfg: DesignConfig, cells) -> list[str]:
    from .split import cell_of_point

    return [f.name for f in cfg.geometry.faces if f.kind != "base"
            and cell_of_point(cfg, f.centre_mm) in cells]


def _mesh_of(shape, tmpdir: Path, name: str):
    import trimesh

    from .cad import export_mesh_and_step

    raw = tmpdir / f".{name}.raw.stl"
    export_mesh_and_step(shape, raw)
    mesh = trimesh.load(str(raw), force="mesh")
    raw.unlink()
    return mesh


def write_parts(cfg: DesignConfig, body, groups, pins, parts_dir: Path, inlays=None) -> list[dict]:
    """Cut ``body`` into the grouped cells, place each solid on the bed, write ``parts/*.stl`` (and with
    printed-in markers ``parts/*.3mf``: the part and its marker cells as a two-extruder print)."""
    import trimesh
    from build123d import Box, Location

    from .cad import export_mesh_and_step
    from .printing import place_on_bed
    from .split import BIG, bands

    parts_dir.mkdir()
    cell_bands = bands(cfg.edge_mm / 2.0)
    h = cfg.geometry.height_mm
    infos = []
    for k, group in enumerate(groups):
        region = None
        for i, j in sorted(group):
            (x0, x1), (y0, y1) = cell_bands[i], cell_bands[j]
            x0, x1, y0, y1 = (max(v, -BIG / 10) if v < 0 else min(v, BIG / 10) for v in (x0, x1, y0, y1))
            box = Location(((x0 + x1) / 2, (y0 + y1) / 2, h / 2)) * Box(x1 - x0, y1 - y0, h + 10.0)
            region = box if region is None else region + box
        piece = body & region
        solids = sorted(piece.solids(), key=lambda s: -s.volume)
        for m, solid in enumerate(solids):
            name = f"part_{k + 1}" + (chr(ord("a") + m) if len(solids) > 1 else "")
            raw = parts_dir / f".{name}.raw.stl"
            export_mesh_and_step(solid, raw)
            mesh = trimesh.load(str(raw), force="mesh")
            raw.unlink()
            T, support = place_on_bed(mesh, cfg.bed_mm, name=name)
            mesh.apply_transform(T)
            mesh.export(str(parts_dir / f"{name}.stl"))
            if inlays is not None:
                from .threemf import write_3mf

                ink = [s_ for s_ in (inlays & region).solids() if _touches(s_, solid)]
                vols = [("body", mesh.vertices, mesh.faces, 1)]
                if ink:
                    from build123d import Compound

                    im = _mesh_of(Compound(ink), parts_dir, name + "_ink")
                    im.apply_transform(T)
                    vols.append(("markers", im.vertices, im.faces, 2))
                write_3mf(parts_dir / f"{name}.3mf", vols)
            bb = solid.bounding_box()
            centre = np.array([(bb.min.X + bb.max.X) / 2, (bb.min.Y + bb.max.Y) / 2])
            cells = sorted(group)
            faces = [f for f in faces_in_cells(cfg, set(cells)) if _face_in_solid(cfg, f, solid)]
            infos.append({
                "name": name, "file": f"parts/{name}.stl", "cells": [list(c) for c in cells],
                "faces": faces, "marker_ids": [cfg.marker_ids()[f] for f in faces if f in cfg.marker_ids()],
                "volume_mm3": float(solid.volume), "mass_g": float(solid.volume) / 1000.0 * PLA_DENSITY_G_CM3,
                "print_size_mm": [float(v) for v in np.ptp(mesh.vertices, axis=0)],
                "support_area_mm2": support, "T_print_ram": T.tolist(),
                "watertight": bool(mesh.is_watertight), "footprint_centre_mm": centre.tolist(),
            })
    return infos


def _touches(a, b) -> bool:
    """Whether two solids' bounding boxes overlap (an inlay and the part whose face it lies in)."""
    A, B = a.bounding_box(), b.bounding_box()
    return (A.min.X <= B.max.X and B.min.X <= A.max.X and A.min.Y <= B.max.Y and B.min.Y <= A.max.Y
            and A.min.Z <= B.max.Z and B.min.Z <= A.max.Z)


def _face_in_solid(cfg: DesignConfig, face_name: str, solid) -> bool:
    """Whether the wall under a face's centre (below the pocket) belongs to ``solid``."""
    from build123d import Vector

    f = cfg.geometry.by_name[face_name]
    p = f.centre_mm - f.normal * (cfg.pocket_depth_mm + (cfg.wall_mm - cfg.pocket_depth_mm) / 2.0)
    return bool(solid.is_inside(Vector(*map(float, p))))


def parts_readme(cfg: DesignConfig, infos: list[dict], pins) -> str:
    ids = cfg.marker_ids()
    lines = ["# Printing and assembling the RAM", "",
             f"Body: edge {cfg.edge_mm:g} mm, {cfg.geometry.width_mm:.1f} mm across the base, "
             f"{cfg.geometry.height_mm:.1f} mm high, wall {cfg.wall_mm:g} mm, base plate {cfg.base_mm:g} mm. "
             f"Bed {'x'.join(f'{v:g}' for v in cfg.bed_mm)} mm.", ""]
    if len(infos) == 1:
        lines += ["The body fits the bed in one piece: print `parts/part_1.stl` as placed (base down).", ""]
    else:
        lines += [f"The body is split into {len(infos)} parts along face edges (the planes x = +-{cfg.edge_mm / 2:g} mm "
                  "and y = +-{:g} mm of the RAM frame), so no sticker crosses a seam. Each STL is already placed "
                  "on the bed in its print orientation (largest flat face down).".format(cfg.edge_mm / 2), "",
                  "| part | faces (marker ids) | print size mm | mass g (PLA, solid) |", "|---|---|---|---|"]
        for p in infos:
            faces = ", ".join(f"{f} ({ids[f]})" if f in ids else f for f in p["faces"]) or "(base plate / inner)"
            size = "x".join(f"{v:.0f}" for v in p["print_size_mm"])
            lines.append(f"| {p['name']} | {faces} | {size} | {p['mass_g']:.0f} |")
        lines += ["", "## Assembly", "",
                  f"1. Print every part (PLA or PETG, 0.2 mm layers, 4 perimeters, 20 % infill). "
                  f"{len(pins)} dowel pins of {cfg.pin_mm:g} mm x {2 * 8:g} mm (steel, or cut from filament) "
                  f"align the parts in the base plate: holes {cfg.pin_mm + 0.2:g} mm, 8 mm deep each side.",
                  "2. Dry-fit all parts with the pins; check that the seams close with no step.",
                  "3. Bolt the part(s) carrying the flange interface to the robot first: 4 x M6 socket screws "
                  "from inside, through the base plate into the tool flange; the 6 mm dowel pin in the flange "
                  "fixes the rotation (the dowel hole lies on RAM +x).",
                  "4. Glue the other parts on (cyanoacrylate or epoxy on the seam faces), pins in place, and "
                  "clamp until cured.",
                  ("5. The markers are printed in: print each part_N.3mf as a two-filament print (light body, "
                   "dark cells on the second extruder). Then map the real target with `ram map`."
                   if cfg.print_markers else
                   "5. Stick the tiles from faces.pdf into the pockets, each id on the face the assembly map "
                   "gives, its top edge as the arrow shows. Then map the real target with `ram map`.")]
    lines += ["", "## Flange interface (ISO 9409-1-50-4-M6, UR5/UR5e)", "",
              f"- 4 x {FLANGE_BOLT_CLEARANCE_MM:g} mm clearance holes on a {FLANGE_PCD_MM:g} mm bolt circle at "
              "45, 135, 225, 315 degrees from RAM +x",
              f"- {FLANGE_RECESS_MM:g} mm centring recess in the base, {FLANGE_DOWEL_MM:g} mm dowel hole on the bolt "
              "circle at 0 degrees (RAM +x)", ""]
    return "\n".join(lines)


def design_summary(cfg: DesignConfig, shell_volume_mm3: float, infos: list[dict], pins, pages: int) -> dict:
    g = cfg.geometry
    angles = dihedral_angles_deg(g)
    kinds = {f.name: f.kind for f in g.faces}
    by_pair: dict[str, list[float]] = {}
    for a, b, ang in angles:
        key = "-".join(sorted((kinds[a], kinds[b])))
        by_pair.setdefault(key, []).append(ang)
    ids = cfg.marker_ids()
    from .provenance import provenance

    return {
        "provenance": provenance(),
        "units": {"lengths": "mm", "map": "m", "angles": "deg", "mass": "g"},
        "parameters": cfg.to_dict(),
        "dictionary": {"opencv": cfg.dict_info.cv_name, "aruco": cfg.dict_info.file_name,
                       "marker_bits": cfg.dict_info.marker_bits, "n_markers": cfg.dict_info.n_markers},
        "derived": {
            "width_mm": g.width_mm, "width_across_corners_mm": g.width_across_corners_mm,
            "height_mm": g.height_mm, "solid_volume_mm3": g.volume_mm3, "shell_volume_mm3": shell_volume_mm3,
            "mass_pla_g": shell_volume_mm3 / 1000.0 * PLA_DENSITY_G_CM3,
            "module_mm": cfg.module_mm, "tile_mm": cfg.tile_mm, "quiet_zone_mm": cfg.quiet_mm,
            "quiet_zone_modules": cfg.quiet_mm / cfg.module_mm,
            "dihedral_deg": {k: sorted(set(round(v, 6) for v in vals)) for k, vals in by_pair.items()},
            "n_squares": len(g.squares()), "n_triangles": sum(f.kind == "triangle" for f in g.faces),
            "sheet_pages": pages,
        },
        "faces": [{"name": f.name, "kind": f.kind, "normal": f.normal.round(12).tolist(),
                   "centre_mm": f.centre_mm.round(9).tolist(), "marker_id": ids.get(f.name),
                   "T_ram_face": T_ram_face(f).round(12).tolist() if f.name in ids else None}
                  for f in g.faces],
        "parts": infos,
        "seam_pins": [{"centre_mm": list(p.centre_mm), "axis": list(p.axis)} for p in pins],
    }


def write_design_without_cad(cfg: DesignConfig, folder: Path) -> Path:
    """``folder``/design.yml (the as-designed marker map) and design.json (this summary, no parts) of ``cfg``,
    without building its CAD: the two files the simulator reads. Returns the design.yml path."""
    folder = Path(folder)
    cfg.design_map().save(folder / "design.yml")
    (folder / "design.json").write_text(json.dumps(design_summary(cfg, 0.0, [], [], 0)))
    return folder / "design.yml"


def run_design(cfg: DesignConfig, out: Path, *, force: bool = False, quiet: bool = False) -> dict:
    """Validate, build everything into a staging folder, then move it onto ``out``. Returns the summary."""
    cfg.validate()                  # bad input fails before the CAD kernel loads (2 s)
    out = Path(out)
    check_output_dir(out, force=force)
    from .split import group_cells, seam_pins

    groups = group_cells(cfg)            # raises for a bed too small, still before the CAD kernel loads
    pins = seam_pins(cfg, groups)
    import build123d  # noqa: F401  (load the CAD kernel before the first progress line)
    import cv2
    import trimesh  # noqa: F401

    from .cad import build_body, export_mesh_and_step
    from .preview import render_preview
    from .sheets import write_face_sheets
    with staged_dir(out) as tmp:
        _say(f"[1/5] body: {len(MARKER_FACES)} marker faces, {len(groups)} part group(s), {len(pins)} seam pins",
             quiet)
        body = build_body(cfg, pins)
        export_mesh_and_step(body, tmp / "ram.stl", tmp / "ram.step")
        inlays = None
        if cfg.print_markers:
            import trimesh as _trimesh

            from .cad import marker_inlay_solids
            from .threemf import write_3mf

            inlays = marker_inlay_solids(cfg)
            bm = _trimesh.load(str(tmp / "ram.stl"), force="mesh")
            im = _mesh_of(inlays, tmp, "ink")
            write_3mf(tmp / "ram_2color.3mf", [("body", bm.vertices, bm.faces, 1), ("markers", im.vertices, im.faces, 2)])
        _say("[2/5] parts for the printer bed", quiet)
        infos = write_parts(cfg, body, groups, pins, tmp / "parts", inlays)
        (tmp / "parts" / "README.md").write_text(parts_readme(cfg, infos, pins))
        _say("[3/5] face sheets", quiet)
        pages = write_face_sheets(cfg, tmp / "faces.pdf")
        _say("[4/5] design map", quiet)
        cfg.design_map().save(tmp / "design.yml")
        summary = design_summary(cfg, float(body.volume), infos, pins, pages)
        (tmp / "design.json").write_text(json.dumps(summary, indent=2) + "\n")
        _say("[5/5] preview and simulation assets (GLB, OBJ, MuJoCo)", quiet)
        cv2.imwrite(str(tmp / "preview.png"), render_preview(cfg))
        from .assets import write_assets

        summary["simulation_assets"] = write_assets(cfg, tmp, tmp / "ram.stl")
        (tmp / "design.json").write_text(json.dumps(summary, indent=2) + "\n")
    _say(f"wrote {final_path(out)}/: ram.step, ram.stl, parts/ ({len(infos)} parts), faces.pdf ({pages} pages), design.yml, "
         f"design.json, preview.png, ram.glb, ram.obj, mujoco/ram.xml", quiet)
    return summary
