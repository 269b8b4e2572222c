"""The initial map: per-marker poses (IPPE), the pose quiver, a spanning tree, rotation and translation
averaging over the quiver's best edges, and initial frame poses (Munoz-Salinas et al. 2018, section 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ramdesign.errors import UserError
from ramdesign.geometry import marker_corners_local
from ramdesign.transforms import R_from_r, invert_T, nearest_rotation, transform_points

from mapper.camera import Camera

AMBIGUITY_RATIO = 3.0      # IPPE: the second solution must reproject this much worse to trust the first


@dataclass(frozen=True)
class MarkerView:
    """One marker in one frame: IPPE's better pose T_cam_marker (and ``T_alt``, the other, when IPPE found
    two), its reprojection error, and whether the two are too close to tell apart."""

    frame: int
    marker: int
    T_cam_marker: np.ndarray
    err_px: float
    ambiguous: bool
    T_alt: np.ndarray | None = None


def ippe_views(camera: Camera, frame: int, ids: np.ndarray, corners: np.ndarray, marker_m: float) -> list[MarkerView]:
    """Both IPPE solutions for each marker; keep the better, flag the ambiguous ones."""
    import cv2

    obj = marker_corners_local(marker_m)
    out = []
    for mid, c in zip(ids, corners):
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, c.reshape(4, 1, 2), camera.K, camera.dist,
                                                   flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if n == 0:
            continue
        errs = np.ravel(errs) if errs is not None else np.zeros(n)
        order = np.argsort(errs)
        best = order[0]
        ambiguous = n > 1 and errs[order[1]] < AMBIGUITY_RATIO * max(errs[best], 0.05)
        T = _T(rvecs[best], tvecs[best])
        alt = _T(rvecs[order[1]], tvecs[order[1]]) if n > 1 else None
        out.append(MarkerView(frame, int(mid), T, float(errs[best]), bool(ambiguous), alt))
    return out


def build_initial_map(views: list[MarkerView], marker_ids: list[int], camera: Camera, marker_m: float,
                      *, root: int | None = None):
    """Marker poses T_root_marker from the quiver. Returns (root id, {id: (4,4)}, edges used)."""
    idx = {m: i for i, m in enumerate(marker_ids)}
    by_frame: dict[int, list[MarkerView]] = {}
    for v in views:
        if not v.ambiguous:
            by_frame.setdefault(v.frame, []).append(v)
    # best edge per pair: lowest sum of reprojection errors, weighted by how oblique/small they are
    best: dict[tuple[int, int], tuple[float, np.ndarray]] = {}
    for vs in by_frame.values():
        for a in range(len(vs)):
            for b in range(a + 1, len(vs)):
                va, vb = sorted((vs[a], vs[b]), key=lambda v: v.marker)
                cost = va.err_px + vb.err_px + 1e-3 * (va.T_cam_marker[2, 3] + vb.T_cam_marker[2, 3])
                key = (va.marker, vb.marker)
                if key not in best or cost < best[key][0]:
                    best[key] = (cost, invert_T(va.T_cam_marker) @ vb.T_cam_marker)   # T_a_b
    n = len(marker_ids)
    _add_consensus_edges(views, best)
    if not best:
        raise UserError("no frame shows two markers clearly enough to relate them: record a video in which "
                        "at least two markers are seen together, at several angles")
    tree, labels = spanning_forest(n, [(c, idx[a], idx[b]) for (a, b), (c, _) in best.items()])
    ncomp = len(set(labels))
    if ncomp > 1:
        pieces = [sorted(marker_ids[i] for i in range(n) if labels[i] == c) for c in sorted(set(labels))]
        raise UserError("the markers fall into separate groups never seen together: "
                        + " | ".join(",".join(map(str, p)) for p in pieces)
                        + ": record views that show markers of different groups at once")
    counts = {m: 0 for m in marker_ids}
    for v in views:
        counts[v.marker] += 1
    if root is None:
        root = max(marker_ids, key=lambda m: (counts[m], -m))
    adj: dict[int, list[tuple[int, np.ndarray]]] = {i: [] for i in range(n)}
    for i, j in tree:
        a, b = marker_ids[i], marker_ids[j]
        key = (a, b) if (a, b) in best else (b, a)
        T_ab = best[key][1] if key == (a, b) else invert_T(best[key][1])
        adj[i].append((j, T_ab))
        adj[j].append((i, invert_T(T_ab)))
    poses = {idx[root]: np.eye(4)}
    stack = [idx[root]]
    while stack:
        i = stack.pop()
        for j, T_ij in adj[i]:
            if j not in poses:
                poses[j] = poses[i] @ T_ij
                stack.append(j)
    poses = _average(poses, best, idx, root_index=idx[root])
    return root, {marker_ids[i]: T for i, T in poses.items()}, best


def spanning_forest(n: int, edges: list[tuple[float, int, int]]) -> tuple[list[tuple[int, int]], list[int]]:
    """Kruskal's minimum spanning forest of n nodes and undirected edges (cost, i, j): (the tree's edges (i, j)
    in sorted order, as scipy's ``minimum_spanning_tree`` lists them, which sets the order the initial map's
    averaging visits the markers in; each node's component label, the smallest node of its component).

    Written here rather than with scipy.sparse.csgraph because the graph has tens of markers and its import
    was the only use of scipy in ``ram map`` and ``ram estimate`` (0.24 s of a 3.5 s mapping run;
    ``tests/test_mapping.py`` checks it against scipy's)."""
    parent = list(range(n))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    tree = []
    for _, i, j in sorted(edges):
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
            tree.append((i, j))
    return sorted(tree), [find(i) for i in range(n)]


def _add_consensus_edges(views: list[MarkerView], best: dict, *, rot_deg: float = 5.0,
                         rel_dist: float = 0.15) -> None:
    """Edges for the pairs that no unambiguous view relates: small or distant markers are ambiguous to IPPE
    (two poses fit their corners), so each frame offers up to 2 x 2 relative poses for a pair; the true one
    is the same in every frame, the wrong ones wander. Per pair, the candidate that the most frames agree
    with (within ``rot_deg`` and ``rel_dist`` of its distance) is taken, its cost raised so unambiguous
    edges still win where they exist. The rotation tells the candidates apart (IPPE's two poses of a marker
    differ by tens of degrees, at nearly the same distance); the distance only keeps out a mismatch, and a
    marker of 2-3 px modules has its distance from one frame's four corners uncertain by 5-15 % (the OpenCV
    tutorial photos: the candidates that agree within 0.7-3.9 degrees differ by 7-13 % in distance)."""
    by_frame: dict[int, list[MarkerView]] = {}
    for v in views:
        by_frame.setdefault(v.frame, []).append(v)
    cands: dict[tuple[int, int], list[tuple[int, float, np.ndarray]]] = {}
    for f, vs in by_frame.items():
        for a in range(len(vs)):
            for b in range(a + 1, len(vs)):
                va, vb = sorted((vs[a], vs[b]), key=lambda v: v.marker)
                key = (va.marker, vb.marker)
                if key in best or not (va.ambiguous or vb.ambiguous):
                    continue
                poses_a = [va.T_cam_marker] + ([va.T_alt] if va.ambiguous and va.T_alt is not None else [])
                poses_b = [vb.T_cam_marker] + ([vb.T_alt] if vb.ambiguous and vb.T_alt is not None else [])
                for Ta in poses_a:
                    for Tb in poses_b:
                        cands.setdefault(key, []).append((f, va.err_px + vb.err_px, invert_T(Ta) @ Tb))
    for key, cs in cands.items():
        if len({f for f, _, _ in cs}) < 2:
            continue                                   # one frame cannot say which candidate is right
        support = []
        for f0, e0, T0 in cs:
            agree = {f for f, _, T in cs if f != f0 and _close(T0, T, rot_deg, rel_dist)}
            support.append((len(agree), -e0))
        k = max(range(len(cs)), key=lambda i: support[i])
        if support[k][0] >= 1:
            best[key] = (10.0 * (cs[k][1] + 1.0) / support[k][0], cs[k][2])


def _close(A: np.ndarray, B: np.ndarray, rot_deg: float, rel_dist: float) -> bool:
    from ramdesign.transforms import r_from_R

    angle = np.degrees(np.linalg.norm(r_from_R(A[:3, :3].T @ B[:3, :3])))
    d = np.linalg.norm(A[:3, 3] - B[:3, 3])
    return angle < rot_deg and d < rel_dist * max(np.linalg.norm(A[:3, 3]), 1e-9)


def _average(poses: dict[int, np.ndarray], best, idx, *, root_index: int, sweeps: int = 20) -> dict[int, np.ndarray]:
    """Spread the loop error over all quiver edges: chordal rotation averaging (Gauss-Seidel sweeps), then
    translations by linear least squares, the root fixed."""
    R = {i: T[:3, :3].copy() for i, T in poses.items()}
    edges = [(idx[a], idx[b], T, 1.0 / (c + 1e-3)) for (a, b), (c, T) in best.items()]
    for _ in range(sweeps):
        for i in R:
            if i == root_index:
                continue
            acc = np.zeros((3, 3))
            for a, b, T, w in edges:
                if b == i:
                    acc += w * R[a] @ T[:3, :3]            # R_b = R_a R_ab
                elif a == i:
                    acc += w * R[b] @ T[:3, :3].T          # R_a = R_b R_ab^T
            if np.any(acc):
                R[i] = nearest_rotation(acc)
    order = sorted(R)
    col = {i: k for k, i in enumerate(o for o in order if o != root_index)}
    A, rhs = [], []
    for a, b, T, w in edges:
        # t_b - t_a = R_a t_ab
        row = np.zeros((3, 3 * len(col)))
        if b in col:
            row[:, 3 * col[b]:3 * col[b] + 3] += np.eye(3)
        if a in col:
            row[:, 3 * col[a]:3 * col[a] + 3] -= np.eye(3)
        A.append(row * np.sqrt(w))
        rhs.append(R[a] @ T[:3, 3] * np.sqrt(w))
    t = np.linalg.lstsq(np.vstack(A), np.concatenate(rhs), rcond=None)[0] if col else np.zeros(0)
    out = {}
    for i in R:
        T = np.eye(4)
        T[:3, :3] = R[i]
        T[:3, 3] = 0.0 if i == root_index else t[3 * col[i]:3 * col[i] + 3]
        out[i] = T
    return out


def frame_pose(camera: Camera, ids: np.ndarray, corners: np.ndarray, marker_poses: dict[int, np.ndarray],
               marker_m: float):
    """T_cam_map of one frame from all its mapped markers (SQPnP, then LM); None if it cannot be had."""
    import cv2

    local = marker_corners_local(marker_m)
    obj, img = [], []
    for mid, c in zip(ids, corners):
        if int(mid) in marker_poses:
            obj.append(transform_points(marker_poses[int(mid)], local))
            img.append(c)
    if len(obj) < 1:
        return None
    obj = np.vstack(obj)
    img = np.vstack(img)
    ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        return None
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec, tvec)
    return _T(rvec, tvec)


def _T(rvec: np.ndarray, tvec: np.ndarray) -> np.ndarray:
    """(4,4) from OpenCV's (3,1) rvec and tvec (``T_from_rt`` without building the (6,) rt first: this runs
    for every marker of every frame)."""
    T = np.eye(4)
    T[:3, :3] = R_from_r(rvec.reshape(3))
    T[:3, 3] = tvec.reshape(3)
    return T
