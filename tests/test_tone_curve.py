"""The tone curve measured from a video's own marker edges (``tone_curve``): recovered on rendered frames
through curves it was not given, left out on a linear sensor, and read per pixel by the refiner."""

import numpy as np
import pytest

from mapper.camera import thesis_webcam
from mapper.detection import site_blur, tone_curve
from mapper.detection.corners import EdgeRefiner
from mapper.detection.detect import detect_one, make_detector
from mapper.sim.camera_processing import PROFILES, CameraProcessing, ToneCurve, random_camera
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel
from ramdesign.config import DesignConfig


def _measure(processing: CameraProcessing) -> tone_curve.ToneCurveFit:
    """The tone curve as `ram estimate --tone-curve` measures it, from the first frames of five stations."""
    cfg = DesignConfig().validate()
    cam = thesis_webcam()
    sim = Simulator(TargetModel.from_map(cfg, cfg.design_map()), cam,
                    SimConfig(trajectory="stations", frames=30, seed=3))
    sim.processing, sim._wb_gains = processing, np.ones(3)
    ref = EdgeRefiner.for_camera(cam, cfg.dict_info)
    det = make_detector(cfg.dict_info)

    def found(img):
        fd = detect_one(0, img, det, None, None)
        return fd.ids, fd.corners

    frames = ((k, sim.camera_image(k)[0]) for k in range(0, 30, 5))
    list(site_blur.primed(ref, frames, found, tone=True))
    return ref.tone


def _true_inverse(tone: ToneCurve, lo: float, hi: float) -> np.ndarray:
    """(256,) the true linear level of each grey level, 0 at lo and 1 at hi."""
    x = np.linspace(0.0, 1.0, 200001)
    lin = np.interp(np.arange(256) / 255.0, tone(x), x)
    a, b = np.interp([lo, hi], np.arange(256.0), lin)
    return (lin - a) / (b - a)


@pytest.mark.slow
@pytest.mark.parametrize("tone", [ToneCurve("power", gamma=2.2, pedestal=16 / 255), PROFILES["phone"].tone,
                                  random_camera(np.random.default_rng(5)).tone], ids=["gamma", "phone", "random"])
def test_a_tone_curve_is_recovered_from_the_edges(tone):
    fit = _measure(CameraProcessing("tone", tone))
    assert fit.modelled and fit.residual_dn < 0.8 * fit.residual_straight_dn, fit.as_json()
    est = (fit.lut - fit.lo_dn) / (fit.hi_dn - fit.lo_dn)
    codes = np.arange(int(np.ceil(fit.lo_dn)), int(fit.hi_dn) + 1)
    err = np.abs(est - _true_inverse(tone, fit.lo_dn, fit.hi_dn))[codes]
    # a degree-4 log slope does not follow a random spline's every knot: within 0.03-0.07 of the range
    assert err.max() < 0.08 and err.mean() < 0.04, (err.max(), err.mean())


@pytest.mark.slow
def test_a_linear_sensor_is_left_linear():
    fit = _measure(PROFILES["linear"])
    assert fit.edges >= tone_curve.MIN_EDGES and not fit.modelled, fit.as_json()
    assert fit.lut.size == 0                        # the refiner then reads the grey levels as they are
    assert abs(fit.linear_level(0.5 * (fit.lo_dn + fit.hi_dn)) - 0.5) < 0.03


def test_no_edges_no_curve():
    fit = tone_curve.estimate(EdgeRefiner.for_camera(thesis_webcam(), DesignConfig().validate().dict_info), [])
    assert not fit.modelled and fit.lut.size == 0 and "not measured" in fit.describe()
