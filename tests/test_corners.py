"""The corner refiner on rendered frames with exact corners, through camera processing: unbiased under tone
curves, demosaicing, sharpening and compression, where fitting only the outer edges is not."""

import numpy as np
import pytest

from mapper.camera import thesis_webcam
from mapper.detection.corners import EdgeRefiner
from mapper.detection.detect import make_detector
from mapper.sim.camera_processing import PROFILES, CameraProcessing, ToneCurve
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel
from ramdesign.config import DesignConfig

GAMMA_22 = CameraProcessing("gamma 2.2", ToneCurve("power", gamma=2.2))


def _perimeter(c):
    return np.sum(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1))


def _score(processing: CameraProcessing, *, tone_invariant: bool = True, frames: int = 10, min_module_px=0.0):
    """(RMS corner error px, mean perimeter ratio - 1 in ppm, share refined, mean reported sigma px) over
    ``frames`` frames of the orbit of an as-built default target, counting refined markers whose modules are
    at least ``min_module_px``."""
    cfg = DesignConfig().validate()
    model = TargetModel.from_map(cfg, cfg.design_map()).as_built(np.random.default_rng(7), offset_rms_mm=0.8,
                                                                 turn_rms_deg=0.8)
    cam = thesis_webcam()
    sim = Simulator(model, cam, SimConfig(frames=450, seed=4))
    sim.processing = processing
    ref = EdgeRefiner.for_camera(cam, cfg.dict_info, sim.rays, tone_invariant=tone_invariant)
    det = make_detector(cfg.dict_info)
    errors, ratios, sigmas, n, n_ok = [], [], [], 0, 0
    for k in np.linspace(0, 449, frames).astype(int):
        img, truth = sim.frame(int(k))
        c, ids, _ = det.detectMarkers(img)
        if ids is None:
            continue
        keep = [i for i, m in enumerate(ids.ravel()) if str(m) in truth["corners_px"]]
        ids = ids.ravel()[keep]
        c = np.array([c[i].reshape(4, 2) for i in keep], float)
        r = ref.measure(img, ids, c)
        for i, mid in enumerate(ids):
            true = np.array(truth["corners_px"][str(mid)])
            n += 1
            if r.ok[i] and r.module_px[i] >= min_module_px:
                n_ok += 1
                errors.append(r.corners[i] - true)
                ratios.append(_perimeter(r.corners[i]) / _perimeter(true) - 1)
                sigmas.append(r.sigma_px[i])
    e = np.linalg.norm(np.concatenate(errors), axis=1)
    return float(np.sqrt(np.mean(e ** 2))), float(np.mean(ratios) * 1e6), n_ok / n, float(np.mean(sigmas))


@pytest.mark.parametrize("processing", [GAMMA_22, PROFILES["webcam"], PROFILES["phone"]], ids=lambda p: p.name)
def test_corners_are_unbiased_through_camera_processing(processing):
    rms, ppm, refined, sigma = _score(processing)
    assert abs(ppm) < 100, ppm
    assert rms < 0.07, rms
    assert refined > 0.75, refined
    assert 0.005 < sigma < 0.1, sigma


def test_linear_sensor_corners():
    """Markers of 4 px modules and more; smaller ones are refined at their own (larger) sigma."""
    rms, ppm, refined, _ = _score(PROFILES["linear"], min_module_px=4.0)
    assert rms < 0.04 and abs(ppm) < 60 and refined > 0.7, (rms, ppm, refined)


def test_outer_edges_alone_shrink_through_a_tone_curve():
    """Why the inner edges are fitted too: the outer border edge alone moves towards black."""
    rms, ppm, _, _ = _score(GAMMA_22, tone_invariant=False, frames=6)
    assert ppm < -2000 and rms > 0.2, (ppm, rms)
