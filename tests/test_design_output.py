"""`ram design` outputs, checked by their invariants (as build123d's own tests do), not by bytes.

One default and one alternative design are built once for this file (a few seconds each).
"""

import json
import math
import re
import shutil
import subprocess

import numpy as np
import pytest
import trimesh

from conftest import ALT
from ramdesign.config import FLANGE_PCD_MM, DesignConfig
from ramdesign.design_cmd import run_design
from ramdesign.markermap import MarkerMap
from ramdesign.split import BED_MARGIN_MM


pytestmark = pytest.mark.slow   # builds CAD, renders video or PDFs

@pytest.fixture(scope="module", params=["default", "alt"])
def built(request, tmp_path_factory):
    if request.param == "default":
        return request.getfixturevalue("default_design")
    cfg = DesignConfig(**ALT).validate()
    out = tmp_path_factory.mktemp(request.param) / "design"
    summary = run_design(cfg, out, quiet=True)
    return cfg, out, summary


def _ray_first_hit(mesh, origin, direction):
    locs, _, _ = mesh.ray.intersects_location([origin], [direction])
    if len(locs) == 0:
        return None
    return float(np.min(np.linalg.norm(locs - origin, axis=1)))


def test_files_present(built):
    _, out, summary = built
    for name in ("ram.step", "ram.stl", "faces.pdf", "design.yml", "design.json", "preview.png",
                 "parts/README.md"):
        assert (out / name).stat().st_size > 0, name
    assert len(list((out / "parts").glob("*.stl"))) == len(summary["parts"])
    assert not list(out.parent.glob(".design.tmp-*"))


def test_stl_is_watertight_with_analytic_extents(built):
    cfg, out, summary = built
    mesh = trimesh.load(out / "ram.stl", force="mesh")
    assert mesh.is_watertight and mesh.is_winding_consistent
    ext = mesh.bounds[1] - mesh.bounds[0]
    a = cfg.edge_mm
    assert ext[0] == pytest.approx(a * (1 + math.sqrt(2)), abs=0.01)
    assert ext[1] == pytest.approx(a * (1 + math.sqrt(2)), abs=0.01)
    assert ext[2] == pytest.approx(a * (1 + math.sqrt(2) / 2), abs=0.01)
    assert mesh.volume == pytest.approx(summary["derived"]["shell_volume_mm3"], rel=2e-3)
    assert mesh.volume < 0.5 * summary["derived"]["solid_volume_mm3"]   # hollow


def test_step_reloads_as_one_valid_solid(built):
    from build123d import import_step

    cfg, out, summary = built
    shape = import_step(str(out / "ram.step"))
    solids = shape.solids()
    assert len(solids) == 1 and solids[0].is_valid
    assert solids[0].volume == pytest.approx(summary["derived"]["shell_volume_mm3"], rel=1e-6)


def test_face_count_of_the_outer_hull(built):
    cfg, out, _ = built
    mesh = trimesh.load(out / "ram.stl", force="mesh")
    hull = mesh.convex_hull
    normals = np.unique(np.round(hull.face_normals, 4), axis=0)
    assert len(normals) == 18          # 13 squares + 4 triangles + the octagonal base
    assert sum(1 for n in normals if n[2] < -0.99) == 1
    n_by_z = sorted(round(float(n[2]), 3) for n in normals)
    assert n_by_z.count(0.0) == 8 and n_by_z.count(1.0) == 1


def test_pockets_are_tile_sized_and_half_a_millimetre_deep(built):
    cfg, out, _ = built
    mesh = trimesh.load(out / "ram.stl", force="mesh")
    for f in cfg.geometry.squares():
        from ramdesign.geometry import T_ram_face
        T = T_ram_face(f)
        x, n = T[:3, 0], f.normal
        for offset_mm, expect in ((0.0, cfg.pocket_depth_mm),                      # centre: pocket floor
                                  (cfg.tile_mm / 2 - 0.3, cfg.pocket_depth_mm),    # just inside the tile
                                  (cfg.tile_mm / 2 + 0.4, 0.0)):                   # rim: face plane
            p = f.centre_mm + offset_mm * x
            d = _ray_first_hit(mesh, p + 10 * n, -n)
            assert d is not None and d - 10 == pytest.approx(expect, abs=0.02), (f.name, offset_mm)


def test_flange_interface(built):
    cfg, out, _ = built
    mesh = trimesh.load(out / "ram.stl", force="mesh")
    up = np.array([0.0, 0.0, 1.0])
    r = FLANGE_PCD_MM / 2
    inner_top = cfg.geometry.height_mm - cfg.wall_mm
    for k in range(4):   # M6 clearance holes go through the base: first hit is the inside of the top plate
        a = math.radians(45 + 90 * k)
        d = _ray_first_hit(mesh, np.array([r * math.cos(a), r * math.sin(a), -5.0]), up)
        assert d - 5 == pytest.approx(inner_top, abs=0.05)
    # 31.5 mm centring recess 1.5 mm deep, and the 6 mm dowel hole 6 mm deep on +x
    assert _ray_first_hit(mesh, np.array([0.0, 12.0, -5.0]), up) - 5 == pytest.approx(1.5, abs=0.02)
    assert _ray_first_hit(mesh, np.array([0.0, 17.0, -5.0]), up) - 5 == pytest.approx(0.0, abs=0.02)
    assert _ray_first_hit(mesh, np.array([r, 0.0, -5.0]), up) - 5 == pytest.approx(6.0, abs=0.02)


def test_parts_fit_the_bed_and_add_up_to_the_body(built):
    cfg, out, summary = built
    body = trimesh.load(out / "ram.stl", force="mesh")
    total = 0.0
    seen_faces = []
    for p in summary["parts"]:
        mesh = trimesh.load(out / p["file"], force="mesh")
        assert mesh.is_watertight, p["name"]
        lo, hi = mesh.bounds
        assert lo[2] == pytest.approx(0.0, abs=1e-6)                      # resting on the bed
        assert lo[0] >= BED_MARGIN_MM - 1e-6 and lo[1] >= BED_MARGIN_MM - 1e-6
        assert hi[0] <= cfg.bed_mm[0] - BED_MARGIN_MM + 1e-6
        assert hi[1] <= cfg.bed_mm[1] - BED_MARGIN_MM + 1e-6
        assert hi[2] <= cfg.bed_mm[2]
        total += mesh.volume
        seen_faces += [f for f in p["faces"] if f in cfg.marker_ids()]
    assert total == pytest.approx(body.volume, rel=2e-3)
    assert sorted(seen_faces) == sorted(cfg.marker_ids())        # every marker face in exactly one part


def test_default_body_is_split_with_pins():
    cfg = DesignConfig().validate()
    from ramdesign.split import group_cells, seam_pins

    groups = group_cells(cfg)
    assert len(groups) > 1      # 265.6 mm does not fit a 250 x 210 bed
    assert len(seam_pins(cfg, groups)) >= 2 * (len(groups) - 1)
    assert len(group_cells(DesignConfig(bed_mm=(400.0, 400.0, 300.0)).validate())) == 1


def test_design_json(built):
    cfg, out, summary = built
    d = json.loads((out / "design.json").read_text())
    assert d["derived"]["n_squares"] == 13 and d["derived"]["n_triangles"] == 4
    assert d["derived"]["dihedral_deg"]["square-square"] == [135.0]
    assert d["derived"]["width_mm"] == pytest.approx(cfg.edge_mm * (1 + math.sqrt(2)))
    assert d["derived"]["height_mm"] == pytest.approx(cfg.edge_mm * (1 + math.sqrt(2) / 2))
    assert d["derived"]["module_mm"] == pytest.approx(cfg.marker_mm / cfg.dict_info.modules)
    assert 0 < d["derived"]["mass_pla_g"] < 3000
    assert d["parameters"]["first_id"] == cfg.first_id


def test_design_yml_matches_config(built):
    cfg, out, _ = built
    m = MarkerMap.load(out / "design.yml")
    ref = cfg.design_map()
    assert m.ids == ref.ids
    for i in m.ids:
        np.testing.assert_allclose(m.corners_m[i], ref.corners_m[i], atol=1e-9)
        assert m.marker_side_m(i) == pytest.approx(cfg.marker_mm / 1000, rel=1e-7)


def test_preview_picture(built):
    import cv2

    _, out, _ = built
    img = cv2.imread(str(out / "preview.png"))
    assert img is not None and img.shape[0] >= 600
    assert img.std() > 30      # not a blank picture
    # the markers in the picture decode: at least four faces are seen from the preview's viewpoint
    cfg = built[0]
    det = cv2.aruco.ArucoDetector(cfg.dict_info.cv_dictionary())
    _, ids, _ = det.detectMarkers(cv2.cvtColor(img, cv2.COLOR_BGR2GRAY))
    assert ids is not None and len(set(ids.ravel()) & set(cfg.marker_ids().values())) >= 4


def _gcode_xy_extent(path):
    xs, ys = [], []
    pat = re.compile(r"^G1 X([-\d.]+) Y([-\d.]+) E")   # extruding moves only
    with open(path) as fh:
        for line in fh:
            m = pat.match(line)
            if m:
                xs.append(float(m.group(1)))
                ys.append(float(m.group(2)))
    return min(xs), max(xs), min(ys), max(ys)


def test_every_part_slices_in_prusaslicer(built, tmp_path):
    cfg, out, summary = built
    exe = shutil.which("prusa-slicer")
    assert exe, "prusa-slicer is not installed: run `make test` (it installs Debian's prusa-slicer)"
    w, d, h = cfg.bed_mm
    for p in summary["parts"]:
        gcode = tmp_path / f"{p['name']}.gcode"
        res = subprocess.run([exe, "--export-gcode", "--bed-shape", f"0x0,{w:g}x0,{w:g}x{d:g},0x{d:g}",
                              "--max-print-height", f"{h:g}", "--support-material", "--dont-arrange",
                              "--skirts", "0", "--brim-width", "0",
                              "--output", str(gcode), str(out / p["file"])],
                             capture_output=True, text=True, timeout=300)
        assert res.returncode == 0, res.stdout[-2000:] + res.stderr[-2000:]
        text = gcode.read_text()
        used = re.search(r"; filament used \[mm\] = ([\d.]+)", text)
        assert used and float(used.group(1)) > 100.0
        x0, x1, y0, y1 = _gcode_xy_extent(gcode)
        assert 0 <= x0 and x1 <= w and 0 <= y0 and y1 <= d, (p["name"], x0, x1, y0, y1)


def test_textured_mesh_puts_each_marker_where_the_map_says(built):
    """Reload ram.glb; each marker's design corners, looked up through the mesh UVs, land on the texture's
    marker corners, and the texture there decodes to the face's id."""
    import cv2
    from trimesh.triangles import points_to_barycentric

    cfg, out, _ = built
    mesh = trimesh.load(out / "ram.glb", force="mesh")
    tex = np.asarray(mesh.visual.material.baseColorTexture.convert("L"))
    H, W = tex.shape
    dmap = MarkerMap.load(out / "design.yml")
    det = cv2.aruco.ArucoDetector(cfg.dict_info.cv_dictionary())
    tri = mesh.triangles
    for face, mid in cfg.marker_ids().items():
        f = cfg.geometry.by_name[face]
        # the map's corners sit 0.4 mm down in the pocket: their texture point is their projection on the face
        pts = dmap.corners_m[mid] - np.outer((dmap.corners_m[mid] - f.centre_mm / 1000) @ f.normal, f.normal)
        px = []
        for p in pts:
            cand = [k for k in range(len(tri)) if abs(mesh.face_normals[k] @ f.normal - 1) < 1e-9]
            for k in cand:
                b = points_to_barycentric(tri[k][None], p[None])[0]
                if np.all(b > -1e-9):
                    uv = b @ mesh.visual.uv[mesh.faces[k]]
                    px.append([uv[0] * W, (1 - uv[1]) * H])
                    break
        px = np.array(px)
        assert px.shape == (4, 2), face
        # warp that quad (plus a quiet-zone margin) to a square and decode it
        side = 200
        margin = side * cfg.quiet_mm / cfg.marker_mm * 0.9
        dst = np.array([[margin, margin], [side + margin, margin], [side + margin, side + margin],
                        [margin, side + margin]], np.float32)
        Hm = cv2.getPerspectiveTransform(px.astype(np.float32), dst)
        patch = cv2.warpPerspective(tex, Hm, (int(side + 2 * margin), int(side + 2 * margin)))
        c, ids, _ = det.detectMarkers(patch)
        assert ids is not None and int(ids.ravel()[0]) == mid, face
        np.testing.assert_allclose(c[0].reshape(4, 2), dst, atol=2.5)   # 2.5 px of 200: 1 % of the marker


def test_mujoco_model_loads_with_the_shell_mass(built):
    import mujoco

    cfg, out, summary = built
    model = mujoco.MjModel.from_xml_path(str(out / "mujoco" / "ram.xml"))
    body = model.body("ram")
    assert body.mass[0] == pytest.approx(summary["derived"]["mass_pla_g"] / 1000.0, rel=2e-3)
    assert model.site("ram_frame").pos.tolist() == [0.0, 0.0, 0.0]
    assert model.nmeshvert > 0 and model.ntex == 1
