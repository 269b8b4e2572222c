"""`ram demo` end to end on a short run: every stage writes its output, and our figures meet the goals; then
``ram view`` serves the demo's map, stations and a live stream to a real browser (Debian's chromium driven
by playwright), which must show the 13 markers and a pose that moves."""

import contextlib
import json
import shutil
import signal
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow   # builds CAD, renders video or PDFs


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "demo"
    res = subprocess.run([sys.executable, "-m", "estimator.main", "demo", "--out", str(out), "--orbit-frames", "60",
                          "--station-frames", "6"], capture_output=True, text=True, timeout=900)
    return out, res


def test_demo_runs_the_whole_workflow(demo):
    out, res = demo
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


# --- ram view in a real browser ------------------------------------------------------------------------------
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
BROWSER_ARGS = ["--headless=new", "--no-sandbox", "--disable-gpu", "--use-gl=swiftshader",
                "--enable-unsafe-swiftshader", "--disable-background-networking", "--disable-component-update",
                "--disable-sync", "--no-first-run"]


@contextlib.contextmanager
def viewing(*args):
    """``ram view ARGS`` in a subprocess and a headless chromium page on it; the page may reach only the
    viewer (anything else is recorded in ``page.outside`` and refused: the page must work offline)."""
    from playwright.sync_api import sync_playwright

    proc = subprocess.Popen([sys.executable, "-m", "estimator.main", "view", *map(str, args), "--no-browser",
                             "--port", "0", "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), proc.stderr.read()
        with sync_playwright() as pw:
            browser = pw.chromium.launch(executable_path=CHROMIUM, args=BROWSER_ARGS)
            page = browser.new_page(viewport={"width": 1280, "height": 800})
            page.outside = []

            def route(r):
                if r.request.url.startswith(("http://127.0.0.1", "ws://127.0.0.1", "data:", "blob:")):
                    r.continue_()
                else:
                    page.outside.append(r.request.url)
                    r.abort()

            page.route("**/*", route)
            page.goto(url)
            yield page
            browser.close()
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            rc = proc.wait(timeout=10)
            assert rc == 130, proc.stderr.read()[-3000:]     # Ctrl-C stops the server cleanly
        finally:
            proc.kill()


def test_view_shows_the_demo_map_in_a_browser(demo, tmp_path):
    out, _ = demo
    with viewing(out / "map.yml") as page:
        page.wait_for_selector("text=13 markers mapped", timeout=60_000)
        text = page.inner_text("body")
        assert "deviation from the design" in text and "mapping frames" in text
        page.wait_for_timeout(4000)                      # the mesh and overlays arrive over the websocket
        shot = tmp_path / "view.png"
        page.screenshot(path=str(shot))
        assert page.outside == []
    import numpy as np
    from PIL import Image

    img = np.asarray(Image.open(shot).convert("L"), float)
    target = img[150:650, 250:850]                       # where the target sits, left of the panel
    assert target.std() > 25 and (target < 60).mean() > 0.05, "the target region is blank"


def test_view_streams_a_live_pose(demo):
    out, _ = demo
    st = out / "stations"
    with viewing(out / "map.yml", "--live", st / "video.avi", "--camera", st / "camera.yml", "--loop") as page:
        loc = page.get_by_text("live frame", exact=False)
        loc.wait_for(timeout=60_000)
        seen = set()
        for _ in range(40):
            t = loc.inner_text()
            seen.add(t.split("t = ")[1].split(" mm")[0] if "t = " in t else t)
            if len(seen) >= 3:
                break
            page.wait_for_timeout(250)
        assert len(seen) >= 3, seen                      # the target moved between stations
        assert page.outside == []


def test_view_shows_a_design_and_the_stations_of_a_poses_file(demo):
    out, _ = demo
    with viewing(out / "design" / "design.yml") as page:
        page.wait_for_selector("text=13 markers, as designed", timeout=60_000)
    with viewing(out / "map.yml", "--poses", out / "poses.csv") as page:
        page.wait_for_selector("text=5 stations (ISO 9283 RP)", timeout=60_000)
        assert "RP mm" in page.inner_text("body")
