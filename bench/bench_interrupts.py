"""Interrupt stress test: ``ram map`` and ``ram calibrate`` stopped at random moments, as a user's Ctrl-C
(SIGINT to the process group, as a terminal sends it) or a service manager's SIGTERM would stop them.

Each run must exit within 5 s of the signal with status 130 (SIGINT) or 143 (SIGTERM), leave no output and
no temporary file, and leave no process of its session behind. Runs that finished before the signal landed
are counted apart (their outputs are then complete, which is also correct). The moments are drawn from a
seeded generator over each command's uninterrupted run time, so start-up, detection, the solve and the
writing of outputs all get hit.

    python bench/bench_interrupts.py [--trials 50] [--seed 1] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RAM, ROOT, orbit  # noqa: E402

DATA = ROOT / "tests" / "data"
EXIT_WITHIN_S = 5.0


def commands(out: Path) -> dict[str, tuple[list[str], list[Path]]]:
    """name -> (argv, the outputs it writes) with outputs in ``out``."""
    sim = orbit("webcam")
    return {
        "map": ([*RAM, "map", str(sim / "video.avi"), "--camera", str(sim / "camera.yml"), "--marker-mm", "88",
                 "--out", str(out / "map.yml"), "--report", str(out / "map_report")],
                [out / "map.yml", out / "map.json", out / "map_report", out / "map_camera.yml"]),
        "calibrate": ([*RAM, "calibrate", str(DATA / "caliscope" / "cam_0.mp4"), "--squares", "4x5", "--square-mm",
                       "54", "--marker-mm", "40.5", "--dictionary", "DICT_4X4_1000", "--invert",
                       "--out", str(out / "cam.yml"), "--report", str(out / "cal_report")],
                      [out / "cam.yml", out / "cam.json", out / "cal_report"]),
    }


def session_alive(sid: int) -> list[int]:
    """Pids of processes whose session is ``sid`` (children left behind)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == sid and fields[0] != "Z":
                pids.append(int(d.name))
    return pids


def trial(argv, outputs, out: Path, delay_s: float, sig: int) -> dict:
    # a Ctrl-C reaches the command as in a terminal even when this script runs in the background (where
    # the shell starts it with SIGINT ignored, which the command would inherit and Python would keep)
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True,
                            cwd=out, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    time.sleep(delay_s)
    t_sig = time.perf_counter()
    finished_first = proc.poll() is not None
    if not finished_first:
        os.killpg(proc.pid, sig)
    try:
        code = proc.wait(timeout=EXIT_WITHIN_S + 25)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        code = proc.wait()
    exit_s = time.perf_counter() - t_sig
    err = proc.stderr.read().decode(errors="replace")
    proc.stderr.close()
    left = session_alive(proc.pid)
    for pid in left:
        os.kill(pid, signal.SIGKILL)
    temps = [p.name for p in out.iterdir() if p.name.startswith(".")]
    written = [p.name for p in outputs if p.exists()]
    want = {signal.SIGINT: 130, signal.SIGTERM: 143}[sig]
    if finished_first or code == 0:
        ok = code == 0 and not temps and not left
        kind = "finished before the signal"
    else:
        ok = code == want and exit_s <= EXIT_WITHIN_S and not written and not temps and not left \
            and "Traceback" not in err
        kind = "interrupted"
    return {"delay_s": delay_s, "signal": signal.Signals(sig).name, "exit": code, "exit_s": exit_s, "kind": kind,
            "ok": ok, "outputs_left": written, "temporary_files": temps, "processes_left": left,
            "stderr_tail": err.strip().splitlines()[-1:] if not ok else []}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--trials", type=int, default=50)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--json")
    args = ap.parse_args()
    rng = np.random.default_rng(args.seed)
    runs: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as root:
        for name, (argv, _) in commands(Path(root)).items():        # uninterrupted: how long each takes
            t = time.perf_counter()
            subprocess.run(argv, check=True, capture_output=True, cwd=root)
            runs[name] = time.perf_counter() - t
    results = []
    names = list(runs)
    for k in range(args.trials):
        name = names[k % len(names)]
        sig = signal.SIGTERM if rng.random() < 0.3 else signal.SIGINT
        delay = float(rng.uniform(0.05, 1.0) * runs[name])
        with tempfile.TemporaryDirectory() as root:
            argv, outputs = commands(Path(root))[name]
            r = trial(argv, outputs, Path(root), delay, sig) | {"command": name}
        results.append(r)
        print(f"{k + 1:3d} {name:9s} {r['signal']:7s} at {delay:5.2f} s: exit {r['exit']} after {r['exit_s']:.2f} s "
              f"({r['kind']}) {'ok' if r['ok'] else 'FAILED ' + str(r)}", file=sys.stderr, flush=True)
    interrupted = [r for r in results if r["kind"] == "interrupted"]
    res = {"uninterrupted_s": runs, "trials": len(results), "passed": sum(r["ok"] for r in results),
           "interrupted": len(interrupted),
           "exit_after_signal_s": {"median": float(np.median([r["exit_s"] for r in interrupted])) if interrupted else None,
                                   "max": float(max((r["exit_s"] for r in interrupted), default=0.0))},
           "failures": [r for r in results if not r["ok"]]}
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))
    if res["passed"] != res["trials"]:
        raise SystemExit(f"{res['trials'] - res['passed']} of {res['trials']} interrupted runs failed")


if __name__ == "__main__":
    main()
