"""Robot-world / hand-eye calibration for an eye-to-hand camera watching a target on the flange.

Unknowns: T_base_cam (where the camera is in the robot base frame) and T_flange_ram (where the target sits
on the flange). For every station k:  T_base_flange[k] @ T_flange_ram = T_base_cam @ T_cam_ram[k].
OpenCV's ``calibrateRobotWorldHandEye`` gives the start; a joint Gauss-Newton over both transforms on the
position and orientation residuals refines it and gives their covariance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ramdesign.atomic import write_text
from ramdesign.errors import UserError
from ramdesign.filestorage import filestorage_text, open_filestorage
from ramdesign.userfiles import read_text
from ramdesign.transforms import R_from_r, invert_T, r_from_R


@dataclass(frozen=True)
class HandEye:
    T_base_cam: np.ndarray
    T_flange_ram: np.ndarray
    residual_pos_mm: float = float("nan")
    residual_rot_deg: float = float("nan")
    sigma: dict | None = None

    def to_yaml(self) -> str:
        return filestorage_text({"T_base_cam": self.T_base_cam, "T_flange_ram": self.T_flange_ram,
                                 "residual_pos_mm": float(self.residual_pos_mm),
                                 "residual_rot_deg": float(self.residual_rot_deg),
                                 **{k: float(v) for k, v in (self.sigma or {}).items()}})

    def save(self, path: Path) -> None:
        write_text(Path(path), self.to_yaml())

    @classmethod
    def load(cls, path: Path) -> "HandEye":
        fs = open_filestorage(read_text(path, "hand-eye file", "ram handeye writes one"), str(path),
                              "the hand-eye .yml ram handeye wrote")
        try:
            mats = {}
            for key in ("T_base_cam", "T_flange_ram"):
                node = fs.getNode(key)
                m = None if node.empty() else node.mat()
                if m is None or np.asarray(m).shape != (4, 4):
                    raise UserError(f"{path}: {key} is missing or not a 4x4 matrix")
                mats[key] = np.asarray(m, float)
            return cls(mats["T_base_cam"], mats["T_flange_ram"])
        finally:
            fs.release()


def tcp_transform(he: HandEye, tcp_offset_m: np.ndarray):
    """A function T_cam_ram -> T_base_tcp (thesis eq. 3.16); the TCP sits at ``tcp_offset_m`` in the flange
    frame, with the flange's orientation."""
    T_ram_flange = invert_T(he.T_flange_ram)
    T_flange_tcp = np.eye(4)
    T_flange_tcp[:3, 3] = tcp_offset_m
    T_ram_tcp = T_ram_flange @ T_flange_tcp

    def T_base_tcp(T_cam_ram: np.ndarray) -> np.ndarray:
        return he.T_base_cam @ T_cam_ram @ T_ram_tcp
    return T_base_tcp


def solve_handeye(T_base_flange: np.ndarray, T_cam_ram: np.ndarray) -> HandEye:
    """T_base_cam and T_flange_ram from N >= 3 stations (the more, and the more varied, the better)."""
    n = len(T_base_flange)
    if n < 3 or len(T_cam_ram) != n:
        raise UserError(f"hand-eye calibration needs at least 3 robot poses with a target pose each, got {n}")
    X, Z = _closed_form(np.asarray(T_base_flange), np.asarray(T_cam_ram))
    X, Z, cov, res = _refine(np.asarray(T_base_flange), np.asarray(T_cam_ram), X, Z)
    sig = np.sqrt(np.maximum(np.diag(cov), 0.0))
    sigma = {"sigma_base_cam_rot_deg": float(np.degrees(np.sqrt(np.mean(sig[:3] ** 2)))),
             "sigma_base_cam_pos_mm": float(np.sqrt(np.mean(sig[3:6] ** 2)) * 1000),
             "sigma_flange_ram_rot_deg": float(np.degrees(np.sqrt(np.mean(sig[6:9] ** 2)))),
             "sigma_flange_ram_pos_mm": float(np.sqrt(np.mean(sig[9:] ** 2)) * 1000)}
    return HandEye(X, Z, float(np.sqrt(np.mean(np.sum(res[:, 3:] ** 2, axis=1))) * 1000),
                   float(np.degrees(np.sqrt(np.mean(np.sum(res[:, :3] ** 2, axis=1))))), sigma)


def _closed_form(T_base_flange, T_cam_ram):
    """A_k Z = X B_k in closed form with OpenCV's robot-world/hand-eye solver (Shah's method).

    OpenCV solves T_cam_world[k] T_world_base = T_cam_gripper T_gripper_base[k]; ours has the same shape
    with A_k = T_base_flange[k] in the first slot and B_k = T_cam_ram[k] in the last, so its "base2world" is
    our Z = T_flange_ram and its "gripper2cam" our X = T_base_cam.
    """
    import cv2

    R_bw, t_bw, R_gc, t_gc = cv2.calibrateRobotWorldHandEye(
        [T[:3, :3] for T in T_base_flange], [T[:3, 3].reshape(3, 1) for T in T_base_flange],
        [T[:3, :3] for T in T_cam_ram], [T[:3, 3].reshape(3, 1) for T in T_cam_ram])
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = R_gc, np.ravel(t_gc)
    Z = np.eye(4)
    Z[:3, :3], Z[:3, 3] = R_bw, np.ravel(t_bw)
    return X, Z


def _loop(A, B, X, Z):
    """Residual per station: Z^-1 A^-1 X B should be the identity (rotation vector, translation)."""
    out = []
    for a, b in zip(A, B):
        D = invert_T(a @ Z) @ (X @ b)
        out.append(np.r_[r_from_R(D[:3, :3]), D[:3, 3]])
    return np.array(out)


def _refine(A, B, X, Z, iterations: int = 30):
    """Gauss-Newton on both transforms (left increments), numeric Jacobian (12 unknowns, few stations)."""
    def apply(T, d):
        T2 = T.copy()
        T2[:3, :3] = R_from_r(d[:3]) @ T[:3, :3]
        T2[:3, 3] = T[:3, 3] + d[3:]
        return T2

    def f(p):
        return _loop(A, B, apply(X, p[:6]), apply(Z, p[6:])).ravel()

    p = np.zeros(12)
    for _ in range(iterations):
        r = f(p)
        J = np.zeros((len(r), 12))
        for k in range(12):
            e = np.zeros(12)
            e[k] = 1e-7
            J[:, k] = (f(p + e) - f(p - e)) / 2e-7
        step = -np.linalg.lstsq(J, r, rcond=None)[0]
        p = p + step
        if np.max(np.abs(step)) < 1e-12:
            break
    X, Z = apply(X, p[:6]), apply(Z, p[6:])
    r = _loop(A, B, X, Z)
    J = np.zeros((r.size, 12))
    for k in range(12):
        e = np.zeros(12)
        e[k] = 1e-7
        J[:, k] = (_loop(A, B, apply(X, e[:6]), apply(Z, e[6:])).ravel()
                   - _loop(A, B, apply(X, -e[:6]), apply(Z, -e[6:])).ravel()) / 2e-7
    dof = max(r.size - 12, 1)
    s2 = float(np.sum(r * r)) / dof
    cov = np.linalg.pinv(J.T @ J) * s2
    return X, Z, cov, r
