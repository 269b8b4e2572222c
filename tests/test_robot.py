"""The robot chain: UR5 forward kinematics against the thesis's tables, hand-eye on simulated motions."""

import subprocess
import sys

import numpy as np
import pytest

from estimator.handeye import HandEye, solve_handeye, tcp_transform
from estimator.robot import UR5, T_from_ur_pose
from ramdesign.transforms import R_from_r, invert_T, r_from_R

RAM = [sys.executable, "-m", "estimator.main"]

# thesis Table 4.6 (joint angles, degrees) and Table 4.7 (TCP position, mm)
JOINTS = [[-90.5, -76.99, -97.13, -4.62, 113.6, 39.55], [-149.95, -90.28, -43.25, -49.21, 125.04, -98.85],
          [30.42, -80.31, -46.36, 9.74, 18.97, -256.45], [-61.09, -117.4, -88.52, 25.53, 60.77, 0.06],
          [-111.58, -126.08, -74.47, 20.85, 111.345, 27.41]]
POSITIONS = [[-79.41, -367.1, 640], [-328.9, -118.7, 890.2], [172.7, -115.4, 890.2], [169.4, -615.7, 389.4],
             [-328.9, -616, 390.2]]


@pytest.mark.parametrize("k", range(5))
def test_ur5_forward_kinematics_reproduces_the_thesis(k):
    T = UR5.fk(JOINTS[k])
    assert np.linalg.norm(T[:3, 3] * 1000 - POSITIONS[k]) < 1.0      # its angles are rounded to 0.01 deg


def test_ur_pose_is_axis_angle():
    T = T_from_ur_pose(0.1, 0.2, 0.3, 0.0, 0.0, np.pi / 2)
    np.testing.assert_allclose(T[:3, :3] @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(T[:3, 3], [0.1, 0.2, 0.3])


def _motions(rng, n=12, noise=1e-4):
    X = np.eye(4)
    X[:3, :3] = R_from_r([0.3, -1.2, 0.5])
    X[:3, 3] = [1.2, -0.4, 0.6]
    Z = np.eye(4)
    Z[:3, :3] = R_from_r([0.05, 0.02, 0.4])
    Z[:3, 3] = [0.003, -0.002, 0.01]
    q = rng.uniform(-150, 150, (n, 6))
    A = np.array([UR5.fk(x) for x in q])
    B = []
    for a in A:
        N = np.eye(4)
        N[:3, :3] = R_from_r(rng.normal(0, noise, 3))
        N[:3, 3] = rng.normal(0, noise, 3)
        B.append(invert_T(X) @ a @ Z @ N)
    return q, A, np.array(B), X, Z


def test_handeye_recovers_known_transforms(rng):
    _, A, B, X, Z = _motions(rng)
    he = solve_handeye(A, B)
    assert np.linalg.norm(he.T_base_cam[:3, 3] - X[:3, 3]) < 5e-4
    assert np.linalg.norm(he.T_flange_ram[:3, 3] - Z[:3, 3]) < 5e-4
    assert np.degrees(np.linalg.norm(r_from_R(he.T_base_cam[:3, :3].T @ X[:3, :3]))) < 0.05
    assert he.residual_pos_mm < 1.0 and he.sigma["sigma_base_cam_pos_mm"] > 0
    # the TCP chain (thesis eq. 3.16): base <- cam <- ram <- flange (<- tcp)
    f = tcp_transform(he, np.zeros(3))
    np.testing.assert_allclose(f(B[0])[:3, 3], A[0][:3, 3], atol=1e-3)


def test_handeye_cli(tmp_path, rng):
    from ramdesign.transforms import quat_from_R

    q, A, B, X, Z = _motions(rng, n=8)
    poses = tmp_path / "poses.csv"
    lines = ["frame,time_s,n_markers,marker_ids,reproj_rms_px,tx_m,ty_m,tz_m,qw,qx,qy,qz,sigma_pos_mm,sigma_rot_deg"]
    for k, T in enumerate(B):
        qq = quat_from_R(T[:3, :3])
        lines.append(f"{k},{k / 30},5,0 1 2 3 4,0.02,{T[0, 3]},{T[1, 3]},{T[2, 3]},{qq[0]},{qq[1]},{qq[2]},{qq[3]},0.02,0.001")
    poses.write_text("\n".join(lines) + "\n")
    robot = tmp_path / "robot.csv"
    robot.write_text("frame,j1_deg,j2_deg,j3_deg,j4_deg,j5_deg,j6_deg\n"
                     + "\n".join(f"{k}," + ",".join(f"{v:.9f}" for v in qk) for k, qk in enumerate(q)) + "\n")
    out = tmp_path / "handeye.yml"
    res = subprocess.run([*RAM, "handeye", "--poses", str(poses), "--robot", str(robot), "--out", str(out)],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    he = HandEye.load(out)
    assert np.linalg.norm(he.T_base_cam[:3, 3] - X[:3, 3]) < 1e-3
    bad = tmp_path / "bad.csv"
    bad.write_text("frame,a,b\n0,1,2\n")
    res = subprocess.run([*RAM, "handeye", "--poses", str(poses), "--robot", str(bad), "--out", str(tmp_path / "h2.yml")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "columns must be" in res.stderr and not (tmp_path / "h2.yml").exists()
    few = tmp_path / "few.csv"
    few.write_text("\n".join(robot.read_text().splitlines()[:3]) + "\n")
    res = subprocess.run([*RAM, "handeye", "--poses", str(poses), "--robot", str(few), "--out", str(tmp_path / "h3.yml")],
                         capture_output=True, text=True)
    assert res.returncode == 2 and "at least 3" in res.stderr
