"""A shaded preview picture of the designed target with its markers (painter's algorithm with OpenCV).

The body is convex, so back-face culling plus far-to-near painting is exact. This is a picture for people;
the metrological renderer with lens distortion and area integration lives in ``mapper`` (``ram simulate``).
"""

from __future__ import annotations

import math

import numpy as np

from .config import DesignConfig
from .geometry import T_ram_face, marker_corners_local
from .marker_image import marker_tile_image
from .transforms import look_at, transform_points


def render_preview(cfg: DesignConfig, *, size_px: int = 900, azimuth_deg: float = -30.0,
                   elevation_deg: float = 28.0, supersample: int = 2) -> np.ndarray:
    """(size_px, size_px, 3) uint8 BGR picture of the target."""
    import cv2

    g = cfg.geometry
    S = size_px * supersample
    centre = np.array([0.0, 0.0, g.height_mm * 0.45])
    dist = 4.0 * g.width_mm
    az, el = math.radians(azimuth_deg), math.radians(elevation_deg)
    eye = centre + dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
    T_cam_ram = look_at(eye, centre)
    f = 0.82 * S * dist / (g.width_mm * 1.25)
    K = np.array([[f, 0, S / 2], [0, f, S / 2], [0, 0, 1.0]])

    def project(p):
        pc = transform_points(T_cam_ram, p)
        uv = pc @ K.T
        return uv[:, :2] / uv[:, 2:3]

    img = np.full((S, S, 3), 245, np.uint8)
    light = np.array([0.4, -0.5, 0.8])
    light /= np.linalg.norm(light)
    faces = []
    for face in g.faces:
        if face.normal @ (eye - face.centre_mm) <= 0:
            continue   # back face
        faces.append((np.linalg.norm(eye - face.centre_mm), face))
    ids = cfg.marker_ids()
    for _, face in sorted(faces, key=lambda t: -t[0]):
        shade = 0.45 + 0.55 * max(0.0, float(face.normal @ light))
        body = np.array([190, 200, 210], float) * shade
        q = project(face.vertices_mm)
        cv2.fillPoly(img, [np.round(q * 16).astype(np.int32)], body.tolist(), lineType=cv2.LINE_AA, shift=4)
        if face.name in ids:
            tile_px = 512
            quiet_px = int(round(tile_px * cfg.quiet_mm / cfg.tile_mm))
            tile = marker_tile_image(cfg.dict_info, ids[face.name], tile_px - 2 * quiet_px, quiet_px)
            tile_px = tile.shape[0]
            src = np.array([[0, 0], [tile_px, 0], [tile_px, tile_px], [0, tile_px]], np.float32)
            dst = project(transform_points(T_ram_face(face), marker_corners_local(cfg.tile_mm))).astype(np.float32)
            H = cv2.getPerspectiveTransform(src, dst)
            warped = cv2.warpPerspective(tile, H, (S, S), flags=cv2.INTER_AREA, borderValue=0)
            mask = cv2.warpPerspective(np.full_like(tile, 255), H, (S, S), flags=cv2.INTER_LINEAR, borderValue=0)
            a = (mask.astype(np.float32) / 255.0)[..., None]
            col = (warped.astype(np.float32)[..., None] / 255.0 * 0.9 + 0.05) * 255.0 * shade
            img = (img * (1 - a) + col * a).astype(np.uint8)
        cv2.polylines(img, [np.round(q * 16).astype(np.int32)], True, (90, 90, 90), supersample,
                      lineType=cv2.LINE_AA, shift=4)
    out = cv2.resize(img, (size_px, size_px), interpolation=cv2.INTER_AREA)
    cv2.putText(out, f"RAM  edge {cfg.edge_mm:g} mm  marker {cfg.marker_mm:g} mm  {cfg.dict_info.file_name}",
                (16, size_px - 18), cv2.FONT_HERSHEY_SIMPLEX, 0.55, (40, 40, 40), 1, cv2.LINE_AA)
    return out
