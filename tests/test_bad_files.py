"""The error contract at every file boundary: each subcommand, fed a missing file, an empty file, garbage or a
file of another kind in any file argument, says so in one line on stderr, exits 2 and writes nothing."""

import subprocess
import sys

import numpy as np
import pytest

RAM = [sys.executable, "-m", "estimator.main"]

# subcommand -> (arguments with {placeholders} for good files, the file arguments to spoil: a position or a flag)
CASES = {
    "calibrate": (["{video}", "--board", "{board}", "--out", "{out}/cam.yml"], [0, "--board"]),
    "detect": (["{video}", "--camera", "{camera}", "--out", "{out}/det.json"], [0, "--camera"]),
    "map": (["{video}", "--camera", "{camera}", "--design", "{design}", "--out", "{out}/map.yml"],
            [0, "--camera", "--design"]),
    "simulate": (["--design", "{design}", "--camera", "{camera}", "--frames", "2", "--out", "{out}/sim"],
                 ["--design", "--camera"]),
    "estimate": (["{video}", "--map", "{map}", "--camera", "{camera}", "--handeye", "{handeye}",
                  "--out", "{out}/p.csv"], [0, "--map", "--camera", "--handeye"]),
    "check": (["{poses}", "--truth", "{truth}", "--map", "{map}", "--report", "{out}/rep"], [0, "--truth", "--map"]),
    "check-stations": (["{poses}", "--stations", "{stations}", "--report", "{out}/rep"], ["--stations"]),
    "handeye": (["--poses", "{poses}", "--robot", "{robot}", "--out", "{out}/he.yml"], ["--poses", "--robot"]),
    "export": (["{map}", "--format", "json", "--out", "{out}/m.json"], [0]),
}


@pytest.fixture(scope="module")
def good(tmp_path_factory):
    """One good file of every kind: a short simulated video of the default target and what goes with it."""
    from mapper.calibration.board import BoardConfig
    from mapper.camera import Camera
    from ramdesign.config import DesignConfig
    from ramdesign.design_cmd import write_design_without_cad

    root = tmp_path_factory.mktemp("good")
    write_design_without_cad(DesignConfig().validate(), root)
    cam = Camera(320, 240, np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]]), np.zeros(5))
    cam.save(root / "camera.yml")
    res = subprocess.run([*RAM, "simulate", "--design", str(root / "design.yml"), "--camera", str(root / "camera.yml"),
                          "--frames", "3", "--trajectory", "stations", "--stations", "1", "--out", str(root / "sim"),
                          "--quiet"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    BoardConfig().save(root / "board.yml")
    poses = root / "poses.csv"
    header = ("frame,time_s,n_markers,marker_ids,reproj_rms_px,tx_m,ty_m,tz_m,qw,qx,qy,qz,sigma_pos_mm,"
              "sigma_rot_deg")
    poses.write_text(header + "\n" + "".join(f"{k},{k / 30:.4f},3,0 1 2,0.05,0.01,0.02,1.5,1,0,0,0,0.01,0.001\n"
                                             for k in range(6)))
    (root / "robot.csv").write_text("frame,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg\n"
                                    + "".join(f"{k},0,-90,{k},0,90,0\n" for k in range(6)))
    (root / "stations.txt").write_text("0,5\n")
    (root / "handeye.yml").write_text("%YAML:1.0\n---\nT_base_cam: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n"
                                      "   data: [ 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1 ]\n"
                                      "T_flange_ram: !!opencv-matrix\n   rows: 4\n   cols: 4\n   dt: d\n"
                                      "   data: [ 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1 ]\n")
    files = {"video": root / "sim" / "video.avi", "camera": root / "camera.yml", "design": root / "design.yml",
             "map": root / "sim" / "truth_map.yml", "truth": root / "sim" / "truth.json", "poses": poses,
             "board": root / "board.yml", "robot": root / "robot.csv", "stations": root / "stations.txt",
             "handeye": root / "handeye.yml"}
    bad = root / "bad"
    bad.mkdir()
    (bad / "empty.yml").write_text("")
    (bad / "garbage.bin").write_bytes(np.random.default_rng(3).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    (bad / "text.txt").write_text("just some words\nand more words, 1 2 3\n")
    import cv2

    cv2.imwrite(str(bad / "image.png"), np.full((40, 60, 3), 200, np.uint8))
    return files, bad


def _spoil(args: list[str], which, path: str) -> list[str]:
    out = list(args)
    if isinstance(which, int):
        positional = [i for i, a in enumerate(out) if not a.startswith("--") and (i == 0 or not out[i - 1].startswith("--"))]
        out[positional[which]] = path
    else:
        out[out.index(which) + 1] = path
    return out


@pytest.mark.parametrize("kind", ["missing", "empty", "garbage", "text", "image", "other kind"])
@pytest.mark.parametrize("command", sorted(CASES))
def test_every_file_argument_fails_cleanly(good, tmp_path, command, kind):
    files, bad = good
    template, spoilable = CASES[command]
    out = tmp_path / "out"
    out.mkdir()
    good_args = [a.format(out=out, **files) for a in template]
    for which in spoilable:
        if kind == "other kind":
            # a valid file of the toolkit's, given where another kind is expected
            swap = files["camera"] if which not in ("--camera",) else files["map"]
            if which == 0 and command in ("calibrate", "map", "estimate", "detect"):
                swap = files["truth"]
            path = str(swap)
        else:
            path = {"missing": str(tmp_path / "nope.yml"), "empty": str(bad / "empty.yml"),
                    "garbage": str(bad / "garbage.bin"), "text": str(bad / "text.txt"),
                    "image": str(bad / "image.png")}[kind]
        args = _spoil(good_args, which, path)
        res = subprocess.run([*RAM, command.split("-")[0], *args], capture_output=True, text=True, timeout=120)
        lines = res.stderr.strip().splitlines()
        where = f"{command} {which} <- {kind}: {res.stderr[-600:]}"
        assert res.returncode == 2, where
        assert len(lines) == 1 and "Traceback" not in res.stderr, where
        assert path in lines[0] and "<class" not in lines[0], where           # names the file, no internals
        assert list(out.iterdir()) == [], where


@pytest.mark.parametrize("command", sorted(CASES))
def test_an_output_in_a_missing_folder_is_refused_not_created(good, tmp_path, command):
    """A typo in --out must not create a chain of folders: the output's own folder has to exist."""
    files, _ = good
    template, _ = CASES[command]
    args = [a.format(out=tmp_path / "nowhere" / "deeper", **files) for a in template]
    res = subprocess.run([*RAM, command.split("-")[0], *args], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "does not exist" in res.stderr, res.stderr
    assert len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "nowhere").exists()
