"""Simulation assets of the designed target: a textured mesh (GLB, and OBJ + MTL + texture) whose texture
puts every marker exactly where the design map says, and a MuJoCo model with the shell's mass and inertia.

One texture atlas holds a square cell per marker face (PLA rim, paper tile, ink cells at true proportions)
and one plain cell for the triangles and the base. Mesh units: meters (as the map and MuJoCo).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .config import PLA_DENSITY_G_CM3, DesignConfig
from .geometry import MARKER_FACES, T_ram_face
from .marker_image import marker_cells

CELL_PX = 512
GREY_BODY = 165
PAPER = 235
INK = 15


def face_texture(cfg: DesignConfig, marker_id: int, px: int = CELL_PX) -> np.ndarray:
    """(px,px) uint8: one square face seen from outside, top edge up: PLA rim, the tile, the marker."""
    img = np.full((px, px), GREY_BODY, np.uint8)
    s = px / cfg.edge_mm                          # pixels per mm across the face
    def span(size_mm):
        lo = int(round((cfg.edge_mm - size_mm) / 2 * s))
        return lo, int(round((cfg.edge_mm + size_mm) / 2 * s))
    t0, t1 = span(cfg.tile_mm)
    img[t0:t1, t0:t1] = PAPER
    m0, m1 = span(cfg.marker_mm)
    cells = marker_cells(cfg.dict_info, marker_id)
    n = cells.shape[0]
    idx = np.clip(((np.arange(m0, m1) + 0.5 - m0) / (m1 - m0) * n).astype(int), 0, n - 1)
    img[m0:m1, m0:m1] = np.where(cells[np.ix_(idx, idx)], INK, PAPER)
    return img


def atlas(cfg: DesignConfig) -> tuple[np.ndarray, dict[str, tuple[int, int]], tuple[int, int]]:
    """(atlas image, face -> (col,row) cell, plain cell). 4 x 4 cells: 13 marker faces and a plain one."""
    cols = 4
    img = np.full((cols * CELL_PX, cols * CELL_PX), GREY_BODY, np.uint8)
    cell = {}
    ids = cfg.marker_ids()
    for k, face in enumerate(MARKER_FACES):
        c, r = k % cols, k // cols
        img[r * CELL_PX:(r + 1) * CELL_PX, c * CELL_PX:(c + 1) * CELL_PX] = face_texture(cfg, ids[face])
        cell[face] = (c, r)
    return img, cell, (cols - 1, cols - 1)


def textured_mesh(cfg: DesignConfig):
    """trimesh.Trimesh of the outer body in meters with atlas UVs (faces unshared so each has its own UVs)."""
    import trimesh
    from PIL import Image

    img, cell, plain = atlas(cfg)
    n_cells = img.shape[0] // CELL_PX
    verts, uvs, tris = [], [], []
    for f in cfg.geometry.faces:
        v = f.vertices_mm
        if f.name in cell:
            T = T_ram_face(f)
            local = (v - T[:3, 3]) @ T[:3, :2]                    # face coordinates, mm, x right y up
            u = local[:, 0] / cfg.edge_mm + 0.5
            w = local[:, 1] / cfg.edge_mm + 0.5
            c, r = cell[f.name]
        else:
            u = np.full(len(v), 0.5)
            w = np.full(len(v), 0.5)
            c, r = plain
        # OBJ/trimesh convention: uv origin at the image's bottom-left
        uv = np.stack([(c + u) / n_cells, 1.0 - (r + 1 - w) / n_cells], axis=1)
        base = len(verts)
        verts.extend(v / 1000.0)
        uvs.extend(uv)
        for i in range(1, len(v) - 1):
            tris.append([base, base + i, base + i + 1])
    visual = trimesh.visual.TextureVisuals(uv=np.array(uvs), image=Image.fromarray(img).convert("RGB"))
    return trimesh.Trimesh(np.array(verts), np.array(tris), visual=visual, process=False)


def shell_mass_properties(shell_stl: Path) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass kg, centre of mass (3,) m, inertia (3,3) kg m^2 about it) of the printed shell, solid PLA."""
    import trimesh

    m = trimesh.load(str(shell_stl), force="mesh")
    m.apply_scale(0.001)
    m.density = PLA_DENSITY_G_CM3 * 1000.0                       # kg/m^3
    return float(m.mass), np.array(m.center_mass), np.array(m.moment_inertia)


def mujoco_xml(mass: float, com: np.ndarray, inertia: np.ndarray) -> str:
    I = inertia
    return f"""<mujoco model="ram">
  <compiler angle="radian" meshdir="." texturedir="."/>
  <asset>
    <texture name="ram_atlas" type="2d" file="ram_atlas.png"/>
    <material name="ram" texture="ram_atlas"/>
    <mesh name="ram" file="ram.obj"/>
  </asset>
  <worldbody>
    <!-- attach this body to a flange: the RAM frame (base centre, +z up, +x through face E000) is its frame -->
    <body name="ram">
      <inertial pos="{com[0]:.9g} {com[1]:.9g} {com[2]:.9g}" mass="{mass:.9g}"
                fullinertia="{I[0, 0]:.9g} {I[1, 1]:.9g} {I[2, 2]:.9g} {I[0, 1]:.9g} {I[0, 2]:.9g} {I[1, 2]:.9g}"/>
      <geom name="ram" type="mesh" mesh="ram" material="ram" mass="0"/>
      <site name="ram_frame" pos="0 0 0" size="0.004"/>
    </body>
  </worldbody>
</mujoco>
"""


def write_assets(cfg: DesignConfig, folder: Path, shell_stl: Path) -> dict:
    """ram.glb, ram.obj (+ .mtl, texture) and mujoco/ (ram.xml, ram.obj, texture) into ``folder``."""
    from PIL import Image

    mesh = textured_mesh(cfg)
    mesh.export(str(folder / "ram.glb"))
    mesh.export(str(folder / "ram.obj"))                          # writes material.mtl and material_0.png beside
    mj = folder / "mujoco"
    mj.mkdir()
    mesh.export(str(mj / "ram.obj"))                              # MuJoCo reads the vt lines, not the .mtl
    img, _, _ = atlas(cfg)
    Image.fromarray(img).convert("RGB").save(mj / "ram_atlas.png")
    mass, com, inertia = shell_mass_properties(shell_stl)
    (mj / "ram.xml").write_text(mujoco_xml(mass, com, inertia))
    return {"mass_kg": mass, "centre_of_mass_m": com.tolist(), "inertia_kg_m2": inertia.tolist()}
