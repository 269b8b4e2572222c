"""``ram handeye``: the camera in the robot base frame and the target on the flange, from a poses CSV and
the robot's joint angles or TCP poses at the same frames."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

from ramdesign.atomic import check_output_file, final_path, staged_files
from ramdesign.provenance import provenance
from ramdesign.errors import UserError

from estimator.handeye import solve_handeye
from estimator.poses_csv import read_poses
from estimator.robot import ROBOTS, T_from_ur_pose

JOINTS = ["j1_deg", "j2_deg", "j3_deg", "j4_deg", "j5_deg", "j6_deg"]
TCP = ["x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad"]


def read_robot(path: Path, model: str) -> dict[int, np.ndarray]:
    """frame -> T_base_flange, from joint angles (deg) or UR TCP poses (m, axis-angle rad)."""
    path = Path(path)
    if not path.is_file():
        raise UserError(f"{path} not found: give a CSV with frame and {','.join(JOINTS)} or {','.join(TCP)}")
    from ramdesign.userfiles import read_text

    text = read_text(path, "robot CSV", f"give a CSV with frame and {','.join(JOINTS)} or {','.join(TCP)}")
    rows = list(csv.DictReader(text.splitlines()))
    if not rows or "frame" not in rows[0]:
        raise UserError(f"{path}: the first column must be 'frame'")
    cols = set(rows[0])
    if not (set(JOINTS) <= cols or set(TCP) <= cols):
        raise UserError(f"{path}: columns must be frame,{','.join(JOINTS)} or frame,{','.join(TCP)}; "
                        f"found {','.join(rows[0])}")
    robot = ROBOTS[model]
    out = {}
    for r in rows:
        try:
            if set(JOINTS) <= cols:
                out[int(r["frame"])] = robot.fk([float(r[c]) for c in JOINTS])
            else:
                out[int(r["frame"])] = T_from_ur_pose(*(float(r[c]) for c in TCP))
        except (TypeError, ValueError):
            raise UserError(f"{path}: frame {r.get('frame')}: not a number in the robot columns") from None
    return out


def run_handeye(poses: Path, robot_csv: Path, out: Path, *, model: str = "ur5", force: bool = False,
                quiet: bool = False):
    ps = read_poses(poses)
    robot = read_robot(robot_csv, model)
    check_output_file(Path(out), force=force)
    check_output_file(Path(out).with_suffix(".json"), force=force, flag="")
    A, B = [], []
    for k, f in enumerate(ps.frames):
        if ps.valid[k] and int(f) in robot:
            A.append(robot[int(f)])
            B.append(ps.T_cam_map(k))
    if len(A) < 3:
        raise UserError(f"{robot_csv} and {poses} share {len(A)} frames with a target pose: at least 3 robot "
                        "poses are needed (check that both name the same frame numbers)")
    he = solve_handeye(np.array(A), np.array(B))
    side = Path(out).with_suffix(".json")
    summary = {"provenance": provenance(), "poses": final_path(poses), "robot": final_path(robot_csv), "model": model,
               "stations": len(A), "T_base_cam": he.T_base_cam.tolist(), "T_flange_ram": he.T_flange_ram.tolist(),
               "residual_pos_mm": he.residual_pos_mm, "residual_rot_deg": he.residual_rot_deg,
               "sigma": he.sigma}
    with staged_files([Path(out), side]) as (t_yml, t_json):
        t_yml.write_text(he.to_yaml())
        t_json.write_text(json.dumps(summary, indent=2) + "\n")
    if not quiet:
        print(f"wrote {final_path(out)}: {len(A)} poses, loop residual {he.residual_pos_mm:.3f} mm / {he.residual_rot_deg:.4f} deg",
              file=sys.stderr)
    return he
