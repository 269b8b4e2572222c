"""Memory benchmark: peak resident memory of ``ram map`` and ``ram estimate`` on 450, 2000 and 10000 frames.

Long videos are the 450-frame webcam orbit played over and over (re-encoded as MJPG, as a webcam records), so
only the length changes. Peak RSS is the command's whole process tree, threads and all, sampled from /proc,
with its private part beside it (``peak_memory_mib`` says why). What may grow with length: the per-frame
detections (a few hundred bytes a marker) and the poses the bundle adjustment solves for; frames themselves
are decoded ahead into a bounded queue (24 MiB) and dropped.

    python bench/bench_memory.py [--lengths 450,2000,10000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import OUT, RAM, orbit  # noqa: E402


def long_video(n: int) -> Path:
    """The webcam orbit looped to ``n`` frames (cached)."""
    import cv2

    src = orbit("webcam") / "video.avi"
    if n <= 450:
        return src
    path = OUT / f"orbit_loop_{n}.avi"
    if path.exists():
        return path
    cap = cv2.VideoCapture(str(src))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    tmp = path.with_suffix(".tmp.avi")
    w = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"MJPG"), 30, (frames[0].shape[1], frames[0].shape[0]))
    for k in range(n):
        w.write(frames[k % len(frames)])
    w.release()
    os.replace(tmp, path)
    return path


FIELDS = ("VmRSS", "RssAnon", "RssShmem")     # from /proc/<pid>/status: resident, and its private parts


def tree_memory_kib(root: int) -> dict[str, int]:
    """Resident memory (KiB) of ``root`` and all its descendants, from /proc: each of FIELDS summed over the
    tree."""
    children: dict[int, list[int]] = {}
    mem: dict[int, dict[str, int]] = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text().rsplit(")", 1)[1].split()
            status = (d / "status").read_text()
        except OSError:
            continue
        pid = int(d.name)
        children.setdefault(int(stat[1]), []).append(pid)
        mem[pid] = {k: int(v.split()[0]) for k, _, v in (line.partition(":") for line in status.splitlines())
                    if k in FIELDS}
    total, todo = dict.fromkeys(FIELDS, 0), [root]
    while todo:
        p = todo.pop()
        for k, v in mem.get(p, {}).items():
            total[k] += v
        todo += children.get(p, [])
    return total


def peak_memory_mib(argv: list[str]) -> tuple[float, float, float]:
    """(peak resident memory of the command's whole process tree, MiB; the peak of its private part, anonymous
    and shared-memory pages, MiB; seconds) of one run to completion.

    Why both: the resident figure also counts the pages of the libraries' files mapped in, clean and shared
    with the page cache, and how many of those a run maps depends on the kernel and the page cache's state,
    not on the program: on Linux 6.18 (ext4's large folios, a whole folio mapped on a fault) the same ram map
    peaked at 377-381 MiB resident and, an hour later, at 284-292 MiB, its private part 170-178 MiB in both
    (importing numba left 121, then 54 MiB of files resident). The private part is the memory the run
    allocates.

    Sampled from /proc every 20 ms: the kernel's own ru_maxrss would count this script's memory, which a
    child holds between fork and exec (Linux carries the high-water mark through exec)."""
    t = time.perf_counter()
    proc = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    peak = private = 0
    while proc.poll() is None:
        m = tree_memory_kib(proc.pid)
        peak, private = max(peak, m["VmRSS"]), max(private, m["RssAnon"] + m["RssShmem"])
        time.sleep(0.02)
    err = proc.stderr.read().decode(errors="replace")
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(argv)} failed: {err[-500:]}")
    return peak / 1024, private / 1024, time.perf_counter() - t


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--lengths", default="450,2000,10000")
    ap.add_argument("--json")
    args = ap.parse_args()
    sim = orbit("webcam")
    res = {}
    for n in [int(x) for x in args.lengths.split(",")]:
        video = long_video(n)
        m = OUT / f"memory_map_{n}.yml"
        rss_map, priv_map, t_map = peak_memory_mib([*RAM, "map", str(video), "--camera", str(sim / "camera.yml"),
                                       "--marker-mm", "88", "--out", str(m), "--force", "--quiet"])
        rss_est, priv_est, t_est = peak_memory_mib([*RAM, "estimate", str(video), "--map", str(sim / "truth_map.yml"),
                                       "--camera", str(sim / "camera.yml"), "--out", str(OUT / f"memory_poses_{n}.csv"),
                                       "--force", "--quiet"])
        res[n] = {"map_peak_rss_mib": rss_map, "map_peak_private_mib": priv_map, "map_s": t_map,
                  "estimate_peak_rss_mib": rss_est, "estimate_peak_private_mib": priv_est, "estimate_s": t_est}
        print(f"{n:6d} frames: map {rss_map:.0f} MiB resident, {priv_map:.0f} MiB private ({t_map:.1f} s), "
              f"estimate {rss_est:.0f} / {priv_est:.0f} MiB ({t_est:.1f} s)", file=sys.stderr, flush=True)
    print(json.dumps(res, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(res, indent=2))


if __name__ == "__main__":
    main()
