"""The package layout holds: measuring code never loads the simulator, and the guide's Python examples run."""

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DATA = Path(__file__).parent / "data"
RAM = [sys.executable, "-m", "estimator.main"]


def test_detection_calibration_and_solve_load_no_simulator_module():
    code = ("import importlib, pkgutil, sys\n"
            "for pkg in ('camera', 'detection', 'calibration', 'solve'):\n"
            "    p = importlib.import_module('mapper.' + pkg)\n"
            "    for m in pkgutil.iter_modules(p.__path__):\n"
            "        importlib.import_module(f'mapper.{pkg}.{m.name}')\n"
            "import estimator.tracker, estimator.estimate_cmd, estimator.check_cmd, estimator.export\n"
            "sim = sorted(m for m in sys.modules if m.startswith('mapper.sim'))\n"
            "print(sim); sys.exit(1 if sim else 0)\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    assert res.returncode == 0, res.stdout + res.stderr


def test_version_and_provenance_fields():
    from ramdesign import __version__
    from ramdesign.provenance import provenance

    res = subprocess.run([*RAM, "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and res.stdout.strip() == f"ram-toolkit {__version__}"
    p = provenance()
    assert p["version"] == __version__ and re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", p["created"])


def _python_blocks(md: str) -> list[str]:
    return re.findall(r"```python\n(.*?)```", md, flags=re.S)


@pytest.mark.slow
def test_the_guides_python_examples_run(tmp_path):
    """Every ```python block of docs/guide.md, in order, in a folder holding the files the blocks name."""

    from estimator.export import export_text
    from mapper.calibration.board import BoardConfig
    from mapper.calibration.calibrate import calibrate_views, detect_views
    from mapper.detection.video import open_video
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import write_design_without_cad

    calib = tmp_path / "calib"
    calib.mkdir()
    for f in sorted((DATA / "opencv_aruco_calibration").glob("img_*.jpg")):
        shutil.copy(f, calib / f.name)
    # the camera of the photos films the target too: short videos of it, simulated
    board = BoardConfig(5, 7, 40.0, 20.0, "DICT_6X6_250")
    src = open_video(calib)
    camera = calibrate_views(detect_views(src, board, progress=False)[0], board, src.size).camera
    camera.save(tmp_path / "camera.yml")
    cfg = DesignConfig().validate()
    sim_design = tmp_path / "simdesign"
    sim_design.mkdir()
    write_design_without_cad(cfg, sim_design)
    for name, traj in (("mapping", ["--trajectory", "orbit", "--frames", "40", "--distance-m", "0.4,0.6"]),
                       ("run", ["--trajectory", "stations", "--frames", "6", "--stations", "2"])):
        res = subprocess.run([*RAM, "simulate", "--design", str(sim_design / "design.yml"), "--camera",
                              str(tmp_path / "camera.yml"), *traj, "--out", str(tmp_path / name), "--quiet"],
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, res.stderr
        shutil.copy(tmp_path / name / "video.avi", tmp_path / f"{name}.mp4")
    (tmp_path / "map_opencv.yml").write_text(export_text(cfg.design_map(), "opencv"))
    blocks = _python_blocks((ROOT / "docs" / "guide.md").read_text())
    assert len(blocks) >= 2
    script = tmp_path / "guide_examples.py"
    script.write_text("\n\n".join(blocks))
    res = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=900, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    assert (tmp_path / "mytarget" / "design.yml").exists()
    # the tracking loop printed poses
    assert any(re.match(r"\d+ \[", line) for line in res.stdout.splitlines()), res.stdout[-2000:]
