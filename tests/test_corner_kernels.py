"""The compiled (numba) band selection and edge fit agree with the numpy reference implementation."""

import numpy as np

import mapper.corners as corners
from mapper.camera import thesis_webcam
from mapper.simulate import SimConfig, Simulator
from mapper.target import TargetModel
from ramdesign.config import DesignConfig



def test_compiled_and_numpy_refinement_agree(monkeypatch):
    import cv2

    import mapper.edgefit_kernel as kern

    assert kern.fit_kernel is not None and corners.band_kernel is not None, "numba is a dependency: reinstall"
    cfg = DesignConfig().validate()
    cam = thesis_webcam()
    sim = Simulator(TargetModel.from_map(cfg, cfg.design_map()), cam, SimConfig(frames=4))
    ref = corners.EdgeRefiner.for_camera(cam, cfg.dict_info, sim.rays)
    det = cv2.aruco.ArucoDetector(cfg.dict_info.cv_dictionary())
    checked = 0
    for k in range(4):
        img, _ = sim.frame(k)
        c, ids, _ = det.detectMarkers(img)
        ids = ids.ravel()
        c = np.array([x.reshape(4, 2) for x in c], float)
        fast, ok_fast = ref.refine(img, ids, c)
        with monkeypatch.context() as mp:
            mp.setattr(corners, "band_kernel", None)
            mp.setattr(kern, "fit_kernel", None)
            mp.setattr(kern, "levels_kernel", None)
            slow, ok_slow = ref.refine(img, ids, c)
        assert np.array_equal(ok_fast, ok_slow)
        np.testing.assert_allclose(fast[ok_fast], slow[ok_slow], atol=1e-6)
        checked += int(ok_fast.sum())
    assert checked >= 8
