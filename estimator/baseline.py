"""The plain OpenCV pipeline the benchmarks and the demo compare against: ArUco detection with sub-pixel
corners, SQPnP on all the map's corners in view, then OpenCV's LM refinement."""

from __future__ import annotations

import time

import numpy as np

from mapper.camera import Camera
from ramdesign.dictionaries import resolve_dictionary
from ramdesign.markermap import MarkerMap


def opencv_track(frames, mm: MarkerMap, cam: Camera, corners: str = "subpix") -> tuple[list, list[float]]:
    """(T_cam_map or None per frame, seconds per frame) over an iterable of grey images, with OpenCV's
    ``corners`` refinement (``make_detector``), SQPnP on every corner in view, then solvePnPRefineLM."""
    import cv2

    from mapper.detection.detect import make_detector

    det = make_detector(resolve_dictionary(mm.dictionary), corners)
    poses, times = [], []
    for g in frames:
        t = time.perf_counter()
        c, ids, _ = det.detectMarkers(g)
        T = None
        if ids is not None:
            use = [(cc.reshape(4, 2), int(i)) for cc, i in zip(c, ids.ravel()) if int(i) in mm.corners_m]
            if use:
                obj = np.vstack([mm.corners_m[i] for _, i in use])
                img = np.vstack([cc for cc, _ in use])
                ok, rv, tv = cv2.solvePnP(obj, img, cam.K, cam.dist, flags=cv2.SOLVEPNP_SQPNP)
                if ok:
                    rv, tv = cv2.solvePnPRefineLM(obj, img, cam.K, cam.dist, rv, tv)
                    T = np.eye(4)
                    T[:3, :3] = cv2.Rodrigues(rv)[0]
                    T[:3, 3] = tv.ravel()
        times.append(time.perf_counter() - t)
        poses.append(T)
    return poses, times


def centroid_errors(poses, truth_frames: list[dict], mm: MarkerMap, truth: dict[int, np.ndarray],
                    covs: list | None = None) -> dict:
    """Score poses on the target's centroid (a physical point, whatever frame the map is in) against the
    simulator's truth, per frame and per station; rotation after aligning the map to the truth. With
    ``covs``, each pose's covariance (6,6) (``pnp.PoseEstimate.cov``; None where no pose), also each
    frame's squared Mahalanobis distance of the centroid's error under it (``mahalanobis2``)."""
    from estimator.pnp import point_covariance
    from mapper.sim.scoring import map_errors
    from ramdesign.transforms import r_from_R

    from estimator.accuracy import iso9283_rp

    R_fit = map_errors(mm, truth)["R_truth_map"]
    c_map = mm.all_corners_m().mean(axis=0)
    c_true = np.vstack([truth[i] for i in mm.ids if i in truth]).mean(axis=0)
    per, rot, by, d2 = [], [], {}, []
    for k, (T, f) in enumerate(zip(poses, truth_frames)):
        if T is None:
            continue
        Tt = np.array(f["T_cam_ram"])
        d = (T[:3, :3] @ c_map + T[:3, 3]) - (Tt[:3, :3] @ c_true + Tt[:3, 3])
        per.append(float(np.linalg.norm(d) * 1000))
        if covs is not None:
            d2.append(float(d @ np.linalg.solve(point_covariance(T, covs[k], c_map), d)))
        rot.append(float(np.degrees(np.linalg.norm(r_from_R(Tt[:3, :3].T @ T[:3, :3] @ R_fit.T)))))
        by.setdefault(f.get("station", 0), []).append(d)
    bary = {int(s): float(np.linalg.norm(np.mean(v, axis=0)) * 1000) for s, v in by.items()}
    rp = {int(s): iso9283_rp(np.array(v))["RP_mm"] for s, v in by.items()}
    out = {"frames_with_pose": len(per), "per_frame_mm": per, "per_frame_median_mm": float(np.median(per)),
           "per_frame_p95_mm": float(np.percentile(per, 95)), "station_barycentre_error_mm": bary,
           "max_barycentre_error_mm": max(bary.values()), "RP_mm": rp,
           "rotation_median_deg": float(np.median(rot))}
    if covs is not None:
        out["mahalanobis2"] = d2
    return out
