"""Compile every kernel of the mapping and tracking paths once, on a short simulated video, so that no
command's first run on a machine pays for it: ``python -m mapper.warm`` (the Makefile's set-up runs it).

Why: numba compiles a kernel on its first call and caches the machine code (``mapper.jit``); on a fresh
machine the first ``ram map`` spent 40-60 s compiling before it measured anything, and the first ``make
demo`` reported that as its mapping time (65 s against 3.3 s warm). Compiling needs the very argument types
of the real calls, so the reliable warm-up is the real pipeline: the default target's design map, a
16-frame orbit through the webcam profile, ``ram map`` and ``ram estimate`` on it, in a temporary folder.
With a warm cache the same run takes 7-8 s, so ``python -m mapper.warm`` only runs it when some kernel's
cache is empty; 71 s cold on this machine. The commands themselves say when their kernels are not compiled yet
(``jit.cold_kernels``).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

# every module with compiled kernels (tests/test_kernels.py checks that this lists them all)
KERNEL_MODULES = ("mapper.small_linalg", "mapper.camera.undistort_kernel", "mapper.solve.robust",
                  "mapper.solve.bundle_kernel", "mapper.detection.marker_kernel", "mapper.detection.homography_kernel",
                  "mapper.detection.edgefit_kernel", "mapper.detection.edge_groups", "mapper.detection.refine_kernel",
                  "estimator.pose_kernel")


def warm(quiet: bool = False) -> float:
    """Run the mapping and tracking paths on a short simulated video; returns the seconds it took."""
    from estimator.estimate_cmd import run_estimate
    from mapper.sim.simulate import SimConfig
    from mapper.sim.simulate_cmd import run_simulate
    from mapper.solve.map_cmd import run_map
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import write_design_without_cad

    t = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="ram-warm-") as tmp_name:
        tmp = Path(tmp_name)
        cfg = DesignConfig().validate()
        design = write_design_without_cad(cfg, tmp)
        run_simulate(design, None, SimConfig(trajectory="orbit", frames=16, seed=1), tmp / "sim", quiet=True)
        run_map(str(tmp / "sim" / "video.avi"), tmp / "sim" / "camera.yml", None, cfg.dictionary, out=tmp / "map.yml",
                design=design, quiet=True)
        run_estimate(str(tmp / "sim" / "video.avi"), tmp / "map.yml", tmp / "sim" / "camera.yml",
                     str(tmp / "poses.csv"), quiet=True)
    dt = time.perf_counter() - t
    if not quiet:
        print(f"compiled kernels ready ({dt:.0f} s)", file=sys.stderr)
    return dt


if __name__ == "__main__":
    import importlib

    from mapper.jit import cold_kernels

    for name in KERNEL_MODULES:
        importlib.import_module(name)
    if not cold_kernels():
        print("kernels already compiled", file=sys.stderr)
    else:
        print("compiling the toolkit's kernels for this machine (once; about a minute)", file=sys.stderr, flush=True)
        warm()
