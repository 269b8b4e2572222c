"""Two-colour 3MF files that PrusaSlicer, Bambu Studio and OrcaSlicer open as a multi-material print: one
object, a volume per filament, each volume assigned to its extruder in PrusaSlicer's model config."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np

CONTENT_TYPES = """<?xml version="1.0" encoding="UTF-8"?>
<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">
 <Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>
 <Default Extension="model" ContentType="application/vnd.ms-package.3dmanufacturing-3dmodel+xml"/>
</Types>
"""
RELS = """<?xml version="1.0" encoding="UTF-8"?>
<Relationships xmlns="http://schemas.openxmlformats.org/package/2006/relationships">
 <Relationship Target="/3D/3dmodel.model" Id="rel-1" Type="http://schemas.microsoft.com/3dmanufacturing/2013/01/3dmodel"/>
</Relationships>
"""


def write_3mf(path: Path, volumes: list[tuple[str, np.ndarray, np.ndarray, int]]) -> None:
    """volumes: (name, vertices (n,3) mm, triangles (m,3) int, extruder 1-based), written as one object."""
    verts, tris, ranges = [], [], []
    base = 0
    t0 = 0
    for name, v, f, ext in volumes:
        verts.append(np.asarray(v, float))
        tris.append(np.asarray(f, int) + base)
        ranges.append((name, t0, t0 + len(f) - 1, ext))
        base += len(v)
        t0 += len(f)
    V = np.vstack(verts)
    F = np.vstack(tris)
    vx = "\n".join(f'     <vertex x="{x:.6f}" y="{y:.6f}" z="{z:.6f}"/>' for x, y, z in V)
    tx = "\n".join(f'     <triangle v1="{a}" v2="{b}" v3="{c}"/>' for a, b, c in F)
    model = f"""<?xml version="1.0" encoding="UTF-8"?>
<model unit="millimeter" xml:lang="en-US" xmlns="http://schemas.microsoft.com/3dmanufacturing/core/2015/02">
 <resources>
  <object id="1" type="model">
   <mesh>
    <vertices>
{vx}
    </vertices>
    <triangles>
{tx}
    </triangles>
   </mesh>
  </object>
 </resources>
 <build>
  <item objectid="1"/>
 </build>
</model>
"""
    vols = "\n".join(f"""  <volume firstid="{a}" lastid="{b}">
   <metadata type="volume" key="name" value="{name}"/>
   <metadata type="volume" key="extruder" value="{ext}"/>
  </volume>""" for name, a, b, ext in ranges)
    config = f"""<?xml version="1.0" encoding="UTF-8"?>
<config>
 <object id="1" instances_count="1">
  <metadata type="object" key="name" value="ram"/>
{vols}
 </object>
</config>
"""
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("[Content_Types].xml", CONTENT_TYPES)
        z.writestr("_rels/.rels", RELS)
        z.writestr("3D/3dmodel.model", model)
        z.writestr("Metadata/Slic3r_PE_model.config", config)


def read_3mf_volumes(path: Path) -> dict[str, tuple[np.ndarray, np.ndarray, int]]:
    """name -> (vertices, triangles, extruder) of a file written by ``write_3mf`` (for tests and tools)."""
    import re

    with zipfile.ZipFile(path) as z:
        model = z.read("3D/3dmodel.model").decode()
        config = z.read("Metadata/Slic3r_PE_model.config").decode()
    V = np.array([[float(a), float(b), float(c)] for a, b, c in
                  re.findall(r'<vertex x="([^"]+)" y="([^"]+)" z="([^"]+)"/>', model)])
    F = np.array([[int(a), int(b), int(c)] for a, b, c in
                  re.findall(r'<triangle v1="(\d+)" v2="(\d+)" v3="(\d+)"/>', model)])
    out = {}
    for a, b, body in re.findall(r'<volume firstid="(\d+)" lastid="(\d+)">(.*?)</volume>', config, re.S):
        name = re.search(r'key="name" value="([^"]+)"', body).group(1)
        ext = int(re.search(r'key="extruder" value="(\d+)"', body).group(1))
        out[name] = (V, F[int(a):int(b) + 1], ext)
    return out
