"""The camera's unsharp mask measured from a video's first frames (``sharpening``), on rendered orbits through
camera processing the estimate was not tuned on: found where a camera sharpens, none where it does not (a tone
curve alone, JPEG alone, the linear sensor), and the corners closer to the truth with it."""

import numpy as np
import pytest

from mapper.camera import thesis_webcam
from mapper.detection import sharpening
from mapper.detection import site_blur as sb
from mapper.detection.corners import EdgeRefiner
from mapper.detection.detect import detect_one, make_detector
from mapper.sim.camera_processing import PROFILES, CameraProcessing, ToneCurve
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel
from ramdesign.config import DesignConfig

# cameras of no named profile: a grey sensor with a power law and a strong mask, a Bayer one with an sRGB
# curve, VNG and a wide mild mask, and the same two without their masks
GREY_SHARP = CameraProcessing("grey, gamma 2, unsharp 1.1 at 0.9 px", ToneCurve("power", gamma=2.0, pedestal=0.03),
                              sharpen_amount=1.1, sharpen_sigma_px=0.9, jpeg_quality=85)
BAYER_SHARP = CameraProcessing("sRGB, VNG, unsharp 0.5 at 1.4 px", ToneCurve("srgb"), bayer=True, demosaic="vng",
                               sharpen_amount=0.5, sharpen_sigma_px=1.4, jpeg_quality=75)
GREY_PLAIN = CameraProcessing("grey, gamma 2", ToneCurve("power", gamma=2.0, pedestal=0.03), jpeg_quality=85)
BAYER_PLAIN = CameraProcessing("sRGB, VNG", ToneCurve("srgb"), bayer=True, demosaic="vng", jpeg_quality=75)


def _scene(processing: CameraProcessing, seed: int = 5):
    cfg = DesignConfig().validate()
    model = TargetModel.from_map(cfg, cfg.design_map()).as_built(np.random.default_rng(3), offset_rms_mm=0.8,
                                                                 turn_rms_deg=0.8)
    cam = thesis_webcam()
    sim = Simulator(model, cam, SimConfig(frames=450, seed=seed))
    sim.processing = processing
    return cfg, cam, sim


def _measured(processing: CameraProcessing):
    """The refiner after ``site_blur.primed`` on the orbit's first frames (what every command does), the
    simulator and the detector."""
    cfg, cam, sim = _scene(processing)
    ref = EdgeRefiner.for_camera(cam, cfg.dict_info, sim.rays)
    det = make_detector(cfg.dict_info)

    def found(img):
        fd = detect_one(0, img, det, None, None)
        return fd.ids, fd.corners

    sb.primed(ref, ((k, sim.frame(k)[0]) for k in range(sb.SAMPLE_FRAMES)), found)
    return ref, sim, det


@pytest.mark.parametrize("processing", [GREY_SHARP, BAYER_SHARP], ids=lambda p: p.name)
def test_a_cameras_unsharp_mask_is_found_near_its_low_frequency_boost(processing):
    """The residual pins down k s^2 (the mask's boost of low frequencies), not k and s apart."""
    ref, _, _ = _measured(processing)
    sh = ref.sharpening
    assert sh.modelled and sh.gain > sharpening.MIN_GAIN, sh.describe()
    boost = sh.amount * sh.sigma_px ** 2
    true = processing.sharpen_amount * processing.sharpen_sigma_px ** 2
    assert 0.5 * true < boost < 2.0 * true, sh.describe()
    assert ref.sharpening.as_json()["modelled"] and "unsharp mask" in sh.describe()


@pytest.mark.parametrize("processing", [GREY_PLAIN, BAYER_PLAIN, PROFILES["linear"]], ids=lambda p: p.name)
def test_a_camera_that_does_not_sharpen_is_modelled_without_a_mask(processing):
    """A tone curve's asymmetric edges, demosaicing and JPEG are not taken for sharpening."""
    ref, _, _ = _measured(processing)
    assert not ref.sharpening.modelled, ref.sharpening.describe()
    assert ref.sharpening.edges >= sharpening.MIN_EDGES
    np.testing.assert_array_equal(ref._usm(None), [0.0, 0.0])       # the edge model is the plain step's


@pytest.mark.slow
def test_the_measured_mask_brings_a_sharpened_cameras_corners_closer():
    """On GREY_SHARP's orbit, the same markers refined with the measured mask and without: the corners closer
    to the truth (0.045 -> 0.042 px RMS over 30 frames; single corners are mostly noise, which the mask does not
    change: the maps, which average it out, gain more, docs/benchmarks.md)."""
    ref, sim, det = _measured(GREY_SHARP)
    assert ref.sharpening.modelled
    errs = {True: [], False: []}
    for k in np.linspace(10, 449, 30).astype(int):
        img, truth = sim.frame(int(k))
        fd = detect_one(0, img, det, None, None)
        keep = [i for i, m in enumerate(fd.ids) if str(m) in truth["corners_px"]]
        ids, c = fd.ids[keep], fd.corners[keep]
        with_mask = ref.measure(img, ids, c)
        without = ref.measure(img, ids, c, usm=np.zeros(2))
        both = with_mask.ok & without.ok
        for i in np.flatnonzero(both):
            T = np.array(truth["corners_px"][str(ids[i])])
            errs[True].append(with_mask.corners[i] - T)
            errs[False].append(without.corners[i] - T)
    rms = {w: float(np.sqrt(np.mean(np.sum(np.concatenate(e) ** 2, axis=1)))) for w, e in errs.items()}
    assert len(errs[True]) >= 100
    assert rms[True] < 0.97 * rms[False], rms
