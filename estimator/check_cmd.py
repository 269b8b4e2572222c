"""``ram check``: what a poses CSV says about accuracy and repeatability, per static station, with plots."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_dir, final_path, staged_dir
from ramdesign.errors import UserError
from ramdesign.provenance import provenance

from estimator.accuracy import find_stations, station_stats
from estimator.poses_csv import read_poses


def read_stations_file(path: Path) -> list[tuple[int, int]]:
    """(first_frame, last_frame) per line of a stations file; '#' starts a comment."""
    from ramdesign.userfiles import read_text

    out = []
    for line in read_text(path, "stations file", "give a text file of 'first_frame,last_frame' lines").splitlines():
        line = line.split("#")[0].strip()
        if not line:
            continue
        try:
            a, b = (int(v) for v in line.replace(",", " ").split()[:2])
        except ValueError:
            raise UserError(f"{path}: each line must be 'first_frame,last_frame', got {line!r}") from None
        out.append((a, b))
    if not out:
        raise UserError(f"{path}: no stations listed")
    return out


def run_check(poses: Path, *, truth: Path | None = None, stations: str = "auto", report: Path | None = None,
              force: bool = False, quiet: bool = False, occlusion: bool = False, input_spec: str | None = None,
              map_path: Path | None = None, camera_path: Path | None = None) -> dict:
    ps = read_poses(poses)
    frames, valid, t, R, n_markers = ps.frames, ps.valid, ps.t, ps.R, ps.n_markers
    if not valid.any():
        raise UserError(f"{poses}: none of its {len(frames)} frames has a pose, so there is nothing to check: "
                        "estimate with the map and camera of that video")
    truth_T = None
    if truth is not None:
        from mapper.sim.scoring import load_truth

        tj = load_truth(truth)
        truth_T = {int(f["frame"]): np.array(f["T_cam_ram"], float) for f in tj["frames"]}
        if map_path is not None:
            # a measured map has its own frame (aligned to the design, not to the fabricated target): compare
            # in it, through the rigid fit of its corners onto the true ones
            T_ram_map = _align_map(Path(map_path), tj, truth)
            truth_T = {f: T @ T_ram_map for f, T in truth_T.items()}
    if report is not None:
        check_output_dir(Path(report), force=force, flag="--report ")
    if stations == "auto":
        runs = find_stations(t, valid)
    else:
        idx = {f: k for k, f in enumerate(frames)}
        runs = [np.array([idx[f] for f in range(a, b + 1) if f in idx and valid[idx[f]]])
                for a, b in read_stations_file(Path(stations))]
        runs = [r for r in runs if len(r)]
    if not runs:
        raise UserError(f"{poses}: no static station found (runs of 5 or more frames that move under 5 mm)")
    out = {"provenance": provenance(), "poses": final_path(poses), "frames": len(frames), "frames_with_pose": int(valid.sum()),
           "markers_per_frame": {"mean": float(n_markers[valid].mean()) if valid.any() else 0.0,
                                 "min": int(n_markers[valid].min()) if valid.any() else 0,
                                 "max": int(n_markers[valid].max()) if valid.any() else 0},
           "stations": []}
    for s, run in enumerate(runs):
        kw = {}
        if truth_T is not None:
            tt = np.array([truth_T[int(frames[k])] for k in run if int(frames[k]) in truth_T])
            if len(tt):
                kw = {"t_true": tt[:, :3, 3].mean(axis=0), "R_true": tt[0][:3, :3]}
        st = station_stats(t[run], R[run], **kw)
        st.update({"station": s + 1, "first_frame": int(frames[run[0]]), "last_frame": int(frames[run[-1]]),
                   "distance_m": float(np.linalg.norm(t[run].mean(axis=0)))})
        out["stations"].append(st)
    if occlusion:
        out["occlusion"] = _occlusion(out, runs, frames, truth_T, input_spec, map_path, camera_path, quiet)
    side = Path(poses).with_suffix(".json")
    if side.is_file():
        out["markers"] = json.loads(side.read_text()).get("markers")
    if not quiet:
        print(_table(out), file=sys.stderr)
    if report is not None:
        with staged_dir(Path(report)) as tmp:
            (tmp / "check.json").write_text(json.dumps(out, indent=2) + "\n")
            _plots(tmp, out, t, runs)
    return out


def _align_map(map_path: Path, truth_json: dict, truth_path: Path) -> np.ndarray:
    """T_ram_map: the true target frame from the map's, by a rigid fit of the corners both have."""
    from ramdesign.markermap import MarkerMap
    from ramdesign.transforms import rigid_fit

    from mapper.sim.scoring import truth_markers

    true = truth_markers(truth_json)
    mm = MarkerMap.load(map_path)
    common = [i for i in mm.ids if i in true]
    if len(common) < 2:
        raise UserError(f"{map_path} and {truth_path} share fewer than two markers: give the map of this target")
    return rigid_fit(np.vstack([mm.corners_m[i] for i in common]), np.vstack([true[i] for i in common]))


def _occlusion(out, runs, frames, truth_T, input_spec, map_path, camera_path, quiet) -> dict:
    """Each station again from 1..N of its markers (needs the video, map and camera)."""
    if not (input_spec and map_path and camera_path):
        raise UserError("--occlusion estimates the stations again: give --input VIDEO, --map and --camera too")
    from mapper.camera import Camera
    from mapper.detection.video import open_video

    from ramdesign.markermap import MarkerMap

    from estimator.occlusion import occlusion_study, station_detections
    from estimator.tracker import Tracker

    mm = MarkerMap.load(Path(map_path))
    cam = Camera.load(camera_path)
    source = open_video(input_spec)
    wanted = {int(frames[k]) for run in runs for k in run}
    dets = station_detections(source, Tracker(mm, cam), wanted)
    rng = np.random.default_rng(0)
    res = {}
    for s, run in enumerate(runs):
        fr = [int(frames[k]) for k in run]
        T_true = None
        if truth_T is not None and fr[0] in truth_T:
            T_true = truth_T[fr[0]]
        res[f"P{s + 1}"] = occlusion_study(dets, fr, mm, cam, rng, T_true=T_true)
    if not quiet:
        print("occlusion: RP (mm, mean over marker subsets) by number of markers used", file=sys.stderr)
        for name, r in res.items():
            cells = "  ".join(f"{n}:{v['RP_mm_mean']:.3f}" for n, v in r["by_count"].items())
            print(f"  {name}  {cells}", file=sys.stderr)
    return res


def _table(out: dict) -> str:
    lines = ["station  frames  dist_m   RP_mm    l_bar_mm  RP_rot_deg(max)" +
             ("   AP_mm   AP_rot_deg  median_err_mm" if "accuracy" in out["stations"][0] else "")]
    for s in out["stations"]:
        rp = s["repeatability"]
        line = (f"P{s['station']:<7} {s['frames']:<7} {s['distance_m']:<8.3f} {rp['RP_mm']:<8.4f} {rp['l_bar_mm']:<9.4f} "
                f"{max(rp['RP_rot_deg']):<15.5f}")
        if "accuracy" in s:
            a = s["accuracy"]
            line += f"  {a['AP_mm']:<7.4f} {a.get('AP_rot_deg', float('nan')):<11.5f} {a['per_frame_median_mm']:.4f}"
        lines.append(line)
    return "\n".join(lines)


def _plots(folder: Path, out: dict, t: np.ndarray, runs: list[np.ndarray]) -> None:
    from ramdesign.report_pages import pyplot, write_report

    plt = pyplot()

    n = len(runs)
    fig, axes = plt.subplots(2, n, figsize=(3.2 * n, 6.2), squeeze=False)
    for j, (run, st) in enumerate(zip(runs, out["stations"])):
        d = (t[run] - t[run].mean(axis=0)) * 1000.0
        for row, (a, b, la, lb) in enumerate(((0, 1, "x", "y"), (0, 2, "x", "z"))):
            ax = axes[row, j]
            ax.scatter(d[:, a], d[:, b], s=6)
            ax.add_patch(plt.Circle((0, 0), st["repeatability"]["RP_mm"], fill=False, color="tab:red"))
            if "accuracy" in st:
                pa = st["accuracy"]["PA_xyz_mm"]
                ax.plot([0, -pa[a]], [0, -pa[b]], color="tab:green")
            ax.set_aspect("equal")
            ax.set_xlabel(f"{la} - mean, mm")
            ax.set_ylabel(f"{lb} - mean, mm")
            if row == 0:
                ax.set_title(f"P{st['station']}: RP {st['repeatability']['RP_mm']:.3f} mm", fontsize=9)
    fig.suptitle("tracked positions about each station's barycentre, mm (red circle: ISO 9283 RP; green: from "
                 "the barycentre to the truth)", fontsize=9)
    fig.tight_layout()
    truth = "accuracy" in out["stations"][0]
    cols = ["station", "frames", "distance\nm", "RP\nmm", "l-bar\nmm", "RP rot deg\n(max axis)"] + \
        (["AP\nmm", "AP rot\ndeg", "median\nerror mm"] if truth else [])
    rows = []
    for st in out["stations"]:
        rp = st["repeatability"]
        row = [f"P{st['station']}", st["frames"], f"{st['distance_m']:.3f}", f"{rp['RP_mm']:.4f}",
               f"{rp['l_bar_mm']:.4f}", f"{max(rp['RP_rot_deg']):.5f}"]
        if truth:
            a = st["accuracy"]
            row += [f"{a['AP_mm']:.4f}", f"{a.get('AP_rot_deg', float('nan')):.5f}", f"{a['per_frame_median_mm']:.4f}"]
        rows.append(row)
    note = ("ISO 9283: RP = l-bar + 3 S_l, the mean distance of the positions from their barycentre plus three "
            "standard deviations of it; RP rot: three standard deviations of the rotation about each axis"
            + ("; AP: the barycentre's distance from the truth." if truth else "."))
    title = "ram check: repeatability" + (" and accuracy" if truth else "") + " per station"
    write_report(folder, "check.pdf", [("stations", fig, (title, cols, rows, note))])
