"""Robot kinematics: standard Denavit-Hartenberg chains with the UR5 and UR5e presets, forward kinematics,
and UR's axis-angle TCP poses.

UR5 parameters: the thesis's Table 4.2 (standard DH; its d1 is 0.089159 m, mistyped as 0.89159 in its 4.4).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ramdesign.transforms import R_from_r


@dataclass(frozen=True)
class DHRobot:
    """Standard DH: T_i = Rz(theta_i) Tz(d_i) Tx(a_i) Rx(alpha_i); lengths in meters, alpha in radians."""

    name: str
    d: tuple[float, ...]
    a: tuple[float, ...]
    alpha: tuple[float, ...]

    def fk(self, joints_deg) -> np.ndarray:
        """(4,4) T_base_flange for joint angles in degrees."""
        q = np.radians(np.asarray(joints_deg, float))
        if q.shape != (len(self.d),):
            raise ValueError(f"{self.name} needs {len(self.d)} joint angles, got {q.shape}")
        T = np.eye(4)
        for th, d, a, al in zip(q, self.d, self.a, self.alpha):
            ct, st, ca, sa = np.cos(th), np.sin(th), np.cos(al), np.sin(al)
            T = T @ np.array([[ct, -st * ca, st * sa, a * ct], [st, ct * ca, -ct * sa, a * st],
                              [0.0, sa, ca, d], [0.0, 0.0, 0.0, 1.0]])
        return T


UR5 = DHRobot("UR5", (0.089159, 0.0, 0.0, 0.10915, 0.09465, 0.0823), (0.0, -0.425, -0.39225, 0.0, 0.0, 0.0),
              (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0))
UR5E = DHRobot("UR5e", (0.1625, 0.0, 0.0, 0.1333, 0.0997, 0.0996), (0.0, -0.425, -0.3922, 0.0, 0.0, 0.0),
               (np.pi / 2, 0.0, 0.0, np.pi / 2, -np.pi / 2, 0.0))
ROBOTS = {"ur5": UR5, "ur5e": UR5E}


def T_from_ur_pose(x, y, z, rx, ry, rz) -> np.ndarray:
    """(4,4) from a UR TCP pose: position in meters, rotation as an axis-angle vector in radians."""
    T = np.eye(4)
    T[:3, :3] = R_from_r(np.array([rx, ry, rz], float))
    T[:3, 3] = [x, y, z]
    return T
