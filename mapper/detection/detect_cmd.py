"""``ram detect``: every frame's detected and refined marker corners as JSON, for other tools (TagSLAM,
COLMAP, a user's own solver) to use our corners.

Format::

    {"units": "px", "dictionary": "ARUCO_MIP_36h12", "camera": "camera.yml", "provenance": {...},
     "frames": [{"frame": 0, "markers": {"3": {"corners_px": [[x, y] x 4], "refined": true,
                                              "sigma_px": 0.02}}}]}

Corners in the pixel convention of docs/conventions.md (OpenCV's: integer coordinates at pixel centres), order TL TR
BR BL. ``sigma_px`` is the corner standard deviation per axis: the refiner's estimate for a refined marker, the
detector's typical error for the others (``corners.detector_sigma_px``: 0.45 px for a marker seen squarely, more
as it is foreshortened). A refined marker also has ``covariance_px2``: the 8 x 8 joint covariance
of its corners (x0 y0 x1 y1 x2 y2 x3 y3, px^2), which ``sigma_px`` summarises: its four corners come from one
homography fit of the marker's edges, so their errors are correlated (a marker's size is better known than four
independent corners would say, its turn less well), and a solver that weighs each marker by the inverse of it gets
the right weights (``ram estimate`` does).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_file, final_path, staged_file
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.provenance import provenance

from mapper.camera import Camera
from mapper.detection.corners import EdgeRefiner, detector_sigma_px
from mapper.detection.detect import account, describe_account, detect_all
from mapper.detection.video import open_video


def detections_json(dets, dictionary_name: str, camera_path: Path) -> dict:
    frames = []
    for d in dets:
        markers = {}
        unrefined = detector_sigma_px(d.corners)
        for i, mid in enumerate(d.ids):
            s = float(d.sigma_px[i]) if d.refined[i] and np.isfinite(d.sigma_px[i]) else float(unrefined[i])
            m = {"corners_px": np.round(d.corners[i], 5).tolist(), "refined": bool(d.refined[i]),
                 "sigma_px": round(s, 5)}
            if d.refined[i] and d.corner_cov is not None:
                m["covariance_px2"] = [[float(f"{v:.4g}") for v in row] for row in d.corner_cov[i].astype(float)]
            markers[str(int(mid))] = m
        frames.append({"frame": int(d.frame), "markers": markers})
    return {"units": "px", "dictionary": dictionary_name, "camera": final_path(camera_path), "provenance": provenance(),
            "detections": account(dets), "frames": frames}


def run_detect(input_spec: str, camera_path: Path, dictionary: str, out: Path, *, refine: bool = True,
               force: bool = False, quiet: bool = False, workers: int | None = None) -> dict:
    """See ``ram detect --help``."""
    d = resolve_dictionary(dictionary)
    camera = Camera.load(camera_path)
    source = open_video(input_spec)
    camera.check_image_size(source.size, camera_file=camera_path, input_name=f"{input_spec}")
    out = Path(out)
    check_output_file(out, force=force)
    refiner = EdgeRefiner.for_camera(camera, d) if refine else None
    if refiner is not None:
        refiner.keep_corner_cov = True
    dets = detect_all(source, camera, d, workers=workers, refine=refine, progress=not quiet, refiner=refiner)
    damaged = source.check_complete()
    if damaged:
        print(damaged, file=sys.stderr, flush=True)
    doc = detections_json(dets, d.file_name, camera_path)
    if refiner is not None:
        doc["sharpening"] = refiner.sharpening.as_json()
        doc["pixel_site_blur"] = refiner.site_blur.as_json()
    with staged_file(out) as tmp:
        tmp.write_text(json.dumps(doc, separators=(",", ":")) + "\n")
    if not quiet:
        print(f"wrote {final_path(out)}: {len(dets)} frames; {describe_account(doc['detections'])}", file=sys.stderr)
    return doc
