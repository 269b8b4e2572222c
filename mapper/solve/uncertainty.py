"""How well the map is known: the covariance of its corners after the bundle adjustment, gauge removed.

The default (``model``) is the inverse of the weighted normal equations, frames marginalised, scaled by the
residual variance. With each observation weighted by its refined corners' own sigma, it is honest on the
simulated orbits (median squared Mahalanobis distance of the true corner errors 1.1-1.8 against chi2's
2.37; all within 2 sigma). Two alternatives stay for comparison: ``cluster`` (the sandwich over contiguous
stretches of the video: too narrow here, 50-85 %) and ``views`` (observations of a marker from the same
direction counted as one look: five times too wide since the corners lost their view-dependent bias).

The map is solved with each marker's corners weighed by their joint 8 x 8 information (``corner_information``),
but its covariance is the inverse of the normal equations with each corner weighed by its own 2 x 2 block
(``Problem.shape``), as if the four corners were independent. Why: the joint information says a marker's
quadrilateral (its size above all) is known to thousandths of a pixel, because one homography fits all its
edges, while the size carries view-dependent biases (50-500 ppm of perimeter on the held-out cameras,
docs/benchmarks.md) that no frame's noise shows; the corners' own blocks do not lean on that. Measured on ten
orbits (six camera profiles, four held-out cameras): the joint solve's maps 8 % closer to the truth on the
geometric mean, and their corners within the reported 2 sigma 97.3 % pooled on the six profiles and 92.8 % on
the held-out four with this covariance, against 94.2 % and 87.0 % with the joint's own (the median squared
Mahalanobis distance 2.3-3.2 there against chi2's 2.37: too narrow throughout).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ramdesign.geometry import marker_corners_local
from ramdesign.transforms import skew

from mapper.solve import bundle


def global_covariance(P: bundle.Problem, mode: str, *, clusters: int = 20, view_bin_deg: float = 20.0):
    """(cov (G,G) of the global unknowns, the residual variance sigma^2 in weighted px^2) after the solve, the
    corners weighed by their own 2 x 2 information (the module docstring says why)."""
    P = dataclasses.replace(P, joint=None)          # the joint shape made again from the corners' own
    w = np.repeat(P.weight[:, None], 4, axis=1)     # outliers are gone: no Huber weights (they would hide some)
    cov_g, sigma2 = bundle.marker_covariance(P, w)
    if mode == "cluster":
        F = len(P.R_f)
        n_clusters = int(min(max(F // 10, 2), clusters))
        cov_g = bundle.cluster_covariance(P, w, (np.arange(F) * n_clusters) // max(F, 1))
    elif mode == "views":
        scale = view_correlation_scale(P, view_bin_deg)
        D = np.ones(cov_g.shape[0])
        others = [m for m in range(len(P.R_m)) if m != P.root]
        for k, m in enumerate(others):
            D[6 * k:6 * k + 6] = np.sqrt(scale[m])
        cov_g = cov_g * np.outer(D, D)
    return cov_g, sigma2


def view_correlation_scale(P: bundle.Problem, bin_deg: float) -> np.ndarray:
    """Per marker: observations / distinct viewing directions (bins of ``bin_deg`` in the marker frame).

    A marker's corner errors depend on how it is seen (perspective, blur, pixel phase), so frames that see it
    from the same direction repeat the same error: they count as one independent look, not many.
    """
    M = len(P.R_m)
    cam_c = -np.einsum("fji,fj->fi", P.R_f, P.t_f)                # camera centres in the map frame
    out = np.ones(M)
    for m in range(M):
        sel = P.active & (P.obs_m == m)
        if not sel.any():
            continue
        v = (cam_c[P.obs_f[sel]] - P.t_m[m]) @ P.R_m[m]            # into the marker frame
        v /= np.linalg.norm(v, axis=1, keepdims=True)
        az = np.degrees(np.arctan2(v[:, 1], v[:, 0]))
        el = np.degrees(np.arcsin(np.clip(v[:, 2], -1, 1)))
        bins = {(int(a // bin_deg), int(e // bin_deg)) for a, e in zip(az, el)}
        out[m] = sel.sum() / len(bins)
    return out


def corner_covariances(P: bundle.Problem, cov_g: np.ndarray, marker_m: float,
                        marker_ids: list[int]) -> dict[int, np.ndarray]:
    """Corner covariances after removing the gauge (a rigid motion of the whole map), so they describe
    the error left after a rigid alignment to the truth."""
    M = len(P.R_m)
    X = marker_corners_local(marker_m)
    G = cov_g.shape[0]
    corners = np.einsum("mij,kj->mki", P.R_m, X) + P.t_m[:, None, :]          # (M,4,3)
    Jc = np.zeros((M, 4, 3, G))
    others = [m for m in range(M) if m != P.root]
    for k, m in enumerate(others):
        q = corners[m] - P.t_m[m]
        Jc[m, :, :, 6 * k:6 * k + 3] = -skew(q)
        Jc[m, :, :, 6 * k + 3:6 * k + 6] = np.eye(3)
    Jc = Jc.reshape(M * 12, G)
    C = Jc @ cov_g @ Jc.T
    c0 = corners.reshape(-1, 3) - corners.reshape(-1, 3).mean(axis=0)
    Gr = np.zeros((M * 12, 6))
    for k in range(M * 4):
        Gr[3 * k:3 * k + 3, :3] = np.eye(3)
        Gr[3 * k:3 * k + 3, 3:] = -skew(c0[k])
    Pm = np.eye(M * 12) - Gr @ np.linalg.pinv(Gr)
    C = Pm @ C @ Pm.T
    blocks = C.reshape(M, 4, 3, M, 4, 3)
    return {mid: np.array([blocks[i, k, :, i, k, :] for k in range(4)]) for i, mid in enumerate(marker_ids)}
