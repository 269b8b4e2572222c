"""Marker occlusion study (the thesis's 4.9, Tables 4.17-4.18): each static station estimated again from
1, 2, ... N of its markers, to show how precision and accuracy fall as markers are hidden."""

from __future__ import annotations

import itertools

import numpy as np

from mapper.camera import Camera
from ramdesign.markermap import MarkerMap

from .accuracy import station_stats
from .pnp import estimate_pose
from .tracker import Tracker

MAX_SUBSETS = 10


def station_detections(source, tracker: Tracker, frames: set[int]) -> dict[int, tuple]:
    """frame -> (ids, refined corners (n,4,2) px, their sigma (n,) px, their joint covariance (n,8,8) px^2;
    the last two None without a refiner) for the frames asked for, as the tracker weighs them."""
    out = {}
    for k, gray in tracker.primed(source):
        if k not in frames:
            continue
        ids, corners = tracker.detect(gray)
        sigma = cov = None
        if len(ids) and tracker.refiner is not None:
            refined, ok, sigma, cov = tracker.refine(gray, ids, corners)
            ids, corners, sigma, cov = ids[ok], refined[ok], sigma[ok], cov[ok]
        out[k] = (ids, corners, sigma, cov)
    return out


def occlusion_study(dets: dict[int, tuple], frames: list[int], mm: MarkerMap,
                    camera: Camera, rng: np.random.Generator, *, T_true: np.ndarray | None = None) -> dict:
    """Per number of markers n: repeatability and (with T_true, the station's T_cam_map truth) accuracy,
    over up to MAX_SUBSETS subsets of the markers every frame of the station saw; dets as
    ``station_detections`` gives them."""
    common = None
    for f in frames:
        s = set(int(i) for i in dets.get(f, (np.zeros(0),))[0])
        common = s if common is None else common & s
    common = sorted(common or [])
    out = {}
    for n in range(1, len(common) + 1):
        combos = list(itertools.combinations(common, n))
        if len(combos) > MAX_SUBSETS:
            pick = rng.choice(len(combos), MAX_SUBSETS, replace=False)
            combos = [combos[i] for i in sorted(pick)]
        rps, aps, lbars = [], [], []
        for subset in combos:
            ts, Rs = [], []
            for f in frames:
                ids, corners, sigma, cov = dets[f]
                keep = np.isin(ids, subset)
                est = estimate_pose(ids[keep], corners[keep], mm.corners_m, camera, None,
                                    sigma_px=None if sigma is None else sigma[keep],
                                    corner_cov=None if cov is None else cov[keep])
                if est is not None:
                    ts.append(est.T_cam_map[:3, 3])
                    Rs.append(est.T_cam_map[:3, :3])
            if len(ts) < 2:
                continue
            kw = {"t_true": T_true[:3, 3], "R_true": T_true[:3, :3]} if T_true is not None else {}
            st = station_stats(np.array(ts), np.array(Rs), **kw)
            rps.append(st["repeatability"]["RP_mm"])
            lbars.append(st["repeatability"]["l_bar_mm"])
            if "accuracy" in st:
                aps.append(st["accuracy"]["AP_mm"])
        if rps:
            out[n] = {"subsets": len(rps), "RP_mm_mean": float(np.mean(rps)), "RP_mm_worst": float(np.max(rps)),
                      "l_bar_mm_mean": float(np.mean(lbars))}
            if aps:
                out[n].update({"AP_mm_mean": float(np.mean(aps)), "AP_mm_worst": float(np.max(aps))})
    return {"markers": common, "by_count": out}
