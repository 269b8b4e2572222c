"""What the benchmarks share: the camera profiles they run on, the cached designs and simulated videos, and
the scores more than one of them uses (coverage levels, a marker's perimeter).

Every corner, map and tracking figure is measured on each of CAMERA_RUNS: the linear sensor (the renderer's
own pixels, which no real camera delivers), the named webcam, phone and filmic profiles, and two cameras drawn
at random (seeds 21 and 22: tone curve, demosaicing, sharpening and compression nobody tuned for). The same
seed drives the orbit video a map is made from and the station video it tracks, so both see one camera.
Videos are cached in outputs/bench/, keyed by their name.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
OUT = ROOT / "outputs" / "bench"
RAM = [sys.executable, "-m", "estimator.main"]
# squared Mahalanobis distances within which 95.45 % of a Gaussian lies (chi-squared, 2 and 3 degrees of
# freedom): the "2-sigma coverage" of corners (2D) and of mapped corners and positions (3D)
CHI2_2D_2SIGMA = 6.18
CHI2_3D_2SIGMA = 8.02


def perimeter_px(c) -> float:
    """The perimeter of the closed polygon c (n,2) px: a marker's corners in order."""
    import numpy as np

    c = np.asarray(c, float)
    return float(np.sum(np.linalg.norm(np.roll(c, -1, axis=0) - c, axis=1)))


# name: (camera profile, seed)
CAMERA_RUNS = {"linear": ("linear", 0), "webcam": ("webcam", 0), "phone": ("phone", 0), "filmic": ("filmic", 0),
               "random 21": ("random", 21), "random 22": ("random", 22)}


def slug(name: str) -> str:
    return name.replace(" ", "")


def design(name: str = "default", kwargs: dict | None = None) -> Path:
    """design.yml (and design.json) of a design, made once."""
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import write_design_without_cad

    d = OUT / f"design_{name}"
    if not (d / "design.json").exists():
        d.mkdir(parents=True, exist_ok=True)
        write_design_without_cad(DesignConfig(**(kwargs or {})).validate(), d)
    return d / "design.yml"


def _rendered_as_now(sim: Path, args: list[str]) -> bool:
    """``sim`` is complete (truth.json) and was rendered with the blur model these args now give: a video
    cached before the blur moved in front of the pixel's integration (``SimConfig.blur_subpixels``) is made
    again."""
    from mapper.sim.simulate import SimConfig

    if not (sim / "truth.json").exists():
        return False
    want = int(args[args.index("--blur-subpixels") + 1]) if "--blur-subpixels" in args else SimConfig().blur_subpixels
    had = json.loads((sim / "truth.json").read_text())["simulation"].get("blur_subpixels", 1)
    return had == want


def simulate(name: str, design_yml: Path, args: list[str]) -> Path:
    """The directory of ``ram simulate`` with ``args``, made once (truth.json marks it complete)."""
    sim = OUT / f"sim_{name}"
    if not _rendered_as_now(sim, args):
        print(f"   simulating {name}", file=sys.stderr, flush=True)
        subprocess.run([*RAM, "simulate", "--design", str(design_yml), *args, "--out", str(sim), "--force",
                        "--quiet"], check=True)
    return sim


def video(sim: Path) -> Path:
    """The video of a simulated scene: ``video.mp4`` when ``ram simulate --h264-crf`` made it, else
    ``video.avi``."""
    return sim / "video.mp4" if (sim / "video.mp4").exists() else sim / "video.avi"


def camera_args(run: str) -> list[str]:
    profile, seed = CAMERA_RUNS[run]
    return ["--camera-profile", profile, "--seed", str(seed)]


def orbit(run: str) -> Path:
    """The 450-frame orbit of the default target (fabricated with --target-seed 0) through camera ``run``."""
    return simulate(f"orbit450_{slug(run)}", design(), ["--trajectory", "orbit", "--frames", "450",
                                                        "--target-seed", "0", *camera_args(run)])


def stations(run: str) -> Path:
    """Five static stations 1.15-1.91 m, 30 frames each, the same target and camera as ``orbit(run)``."""
    return simulate(f"stations5x30_{slug(run)}", design(), ["--trajectory", "stations", "--frames", "150",
                                                            "--target-seed", "0", *camera_args(run)])


def heldout_args(seed: int) -> list[str]:
    """The held-out camera drawn by ``seed`` (``camera_processing.random_camera``) on the default as-built target."""
    return ["--camera-profile", "random", "--seed", str(seed), "--target-seed", "0"]


def heldout_orbit(seed: int) -> Path:
    """The 450-frame orbit through held-out camera ``seed`` (``bench_heldout.py``)."""
    return simulate(f"heldout_orbit450_{seed}", design(), ["--trajectory", "orbit", "--frames", "450",
                                                           *heldout_args(seed)])


def heldout_stations(seed: int) -> Path:
    """Five static stations through held-out camera ``seed``, as ``stations`` for the named runs."""
    return simulate(f"heldout_stations5x30_{seed}", design(), ["--trajectory", "stations", "--frames", "150",
                                                               *heldout_args(seed)])


def seeds_arg(value: str) -> list[int]:
    """'31-38' or '31,35,40'."""
    out: list[int] = []
    for part in value.split(","):
        a, _, b = part.partition("-")
        out.extend(range(int(a), int(b or a) + 1))
    return out


def runs_arg(value: str | None) -> list[str]:
    """--cameras a,b,...: a subset of CAMERA_RUNS (all by default)."""
    if not value:
        return list(CAMERA_RUNS)
    names = [v.strip() for v in value.split(",")]
    bad = [n for n in names if n not in CAMERA_RUNS]
    if bad:
        raise SystemExit(f"unknown camera run {bad[0]!r}: choose from {', '.join(CAMERA_RUNS)}")
    return names


def mapped(run: str) -> Path:
    """The map ``bench_map.py`` measured from ``orbit(run)``."""
    return OUT / f"map_orbit450_{slug(run)}.yml"
