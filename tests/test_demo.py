"""`ram demo` end to end on a short run: every stage writes its output, and our figures meet the goals."""

import json
import subprocess
import sys
import pytest

pytestmark = pytest.mark.slow   # builds CAD, renders video or PDFs


def test_demo_runs_the_whole_workflow(tmp_path):
    out = tmp_path / "demo"
    res = subprocess.run([sys.executable, "-m", "estimator.main", "demo", "--out", str(out), "--orbit-frames", "60",
                          "--station-frames", "6"], capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    assert "RAM toolkit" in res.stdout and "plain OpenCV" in res.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["map"]["ours"]["rms_mm"] < 0.05 and abs(s["map"]["ours"]["scale_ppm"]) < 300
    assert s["stations"]["ours"]["per_frame_median_mm"] < 0.3
    assert s["map"]["opencv"]["rms_mm"] > 0 and s["stations"]["opencv"]["frames_with_pose"] > 0   # it ran
    for f in ("report.pdf", "summary.txt", "map.yml", "poses.csv", "design/ram.step", "orbit/video.avi",
              "stations/truth.json", "check_report/stations.png", "map_report/map3d.png"):
        assert (out / f).stat().st_size > 0, f
    # what it prints and records names the outputs where they are, not the staging folder they were made in
    assert ".tmp-" not in res.stdout + res.stderr, res.stderr
    for f in out.rglob("*"):
        if f.suffix in (".json", ".txt", ".yml", ".csv"):
            assert ".tmp-" not in f.read_text(errors="replace"), f
