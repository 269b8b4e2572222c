"""Which pixels belong to which edge of a marker: the edge groups of a marker's black border stripe in marker
coordinates, tabulated once per marker id, and the compiled selection of a frame's pixels through a
marker's homography (numba; ``tests/oracles.py`` holds the numpy version it is tested against).

Marker coordinates: (u, v) in modules, the marker's outer border square [0, m] x [0, m], u along TL->TR,
v along TL->BL. Sides in corner order: 0 = TL-TR (v = 0), 1 = TR-BR (u = m), 2 = BR-BL (v = m),
3 = BL-TL (u = 0). Per side, a = depth inward from the outer edge and b = position along the side, both in
modules. Edge groups: g = side * (m - 1) + k, k = 0 the outer edge, k >= 1 the inner edge where the black
run from the outer edge ends k modules deep (``depths``). Why a table: classifying a point takes a loop over
the four sides with a dozen tests, and a frame has a few hundred thousand pixels near its markers; a lookup
at 1/20 module is exact, because every window boundary lies on that grid.
"""

from __future__ import annotations

import math

import numpy as np

from mapper.jit import njit

N_BLUR = 4              # blur classes (``blur_class``): the edge fit gives each its own blur

def depths(cells: np.ndarray) -> np.ndarray:
    """(4, m-2) int: per side (corner order) and data cell along it (in the side's direction of travel), the
    depth in modules of the black run from the outer edge inward; m where the run reaches the far border
    (no inner edge). cells: (m,m) bool, True = black, row 0 along the TL-TR edge."""
    m = cells.shape[0]
    out = np.zeros((4, m - 2), np.int64)
    for s in range(4):
        for j in range(m - 2):
            if s == 0:
                line = cells[:, 1 + j]
            elif s == 1:
                line = cells[1 + j, ::-1]
            elif s == 2:
                line = cells[::-1, m - 2 - j]
            else:
                line = cells[m - 2 - j, :]
            k = 0
            while k < m and line[k]:
                k += 1
            out[s, j] = k if k < m - 1 else m
    return out


@njit
def marker_line(s, k, m):
    """The marker line of group (s, k) as (alpha, beta, gamma): alpha u + beta v + gamma = 0, (alpha, beta)
    pointing to the white side (outward for the outer edge, inward for an inner edge)."""
    if s == 0:
        L0, L1, L2 = 0.0, 1.0, -1.0 * k
    elif s == 1:
        L0, L1, L2 = -1.0, 0.0, 1.0 * (m - k)
    elif s == 2:
        L0, L1, L2 = 0.0, -1.0, 1.0 * (m - k)
    else:
        L0, L1, L2 = 1.0, 0.0, -1.0 * k
    if k == 0:
        return -L0, -L1, -L2
    return L0, L1, L2


TABLE_STEP = 0.05        # module; every window boundary (0.5, 1.15, 0.25 and the integers) lies on this grid


@njit
def classify(u, v, dep, m, end, half, junction, union):
    """The edge group of marker point (u, v) (modules), -1 for none or for a point in two groups (with
    ``union``: -2 for a point in two groups, which is then a candidate for both). Group
    (s, 0) within ``half`` module of side s's outer edge and more than ``end`` modules from the corners;
    group (s, k) within ``half`` of the inner edge k deep, along a data cell whose black run is k deep, kept
    ``junction`` modules from a cell end where the depth changes (2D corners)."""
    found = -1
    nfound = 0
    for s in range(4):
        if s == 0:
            a, b = v, u
        elif s == 1:
            a, b = m - u, v
        elif s == 2:
            a, b = m - v, m - u
        else:
            a, b = u, m - v
        if a > -half and a < half:
            if b > end and b < m - end:
                found = s * (m - 1)
                nfound += 1
            continue
        jf = b - 1.0
        if jf < 0.0 or jf >= m - 2:
            continue
        j = int(jf)
        k = dep[s, j]
        if k >= m or not (a > k - half and a < k + half):
            continue
        fb = jf - j
        if (j == 0 or dep[s, j - 1] != k) and fb < junction:
            continue
        if (j == m - 3 or dep[s, j + 1] != k) and fb > 1.0 - junction:
            continue
        found = s * (m - 1) + k
        nfound += 1
    if nfound > 1:
        return -2 if union else -1
    return found


@njit
def group_table(dep, m, end, half, junction, union):
    """(n,n) int8: ``classify`` at the centre of every TABLE_STEP cell of [-1, m + 1]^2 (index (u, v)). One
    byte a cell (4 (m - 1) groups fit for any marker up to 32 modules) keeps a 200 x 200 table in the L1
    cache the candidate scan and the classification read it from: the refinement kernel 6-8 % faster than
    with int16, the results identical."""
    if 4 * (m - 1) > 127:
        raise ValueError("a marker of over 32 modules a side: more edge groups than a group table holds")
    n = int(round((m + 2) / TABLE_STEP))
    out = np.empty((n, n), np.int8)
    for i in range(n):
        u = -1.0 + (i + 0.5) * TABLE_STEP
        for j in range(n):
            out[i, j] = classify(u, -1.0 + (j + 0.5) * TABLE_STEP, dep, m, end, half, junction, union)
    return out


@njit
def _along(g, u, v, m):
    """Position along group g's side, modules (the side's b)."""
    s = g // (m - 1)
    if s == 0:
        return u
    if s == 1:
        return v
    if s == 2:
        return m - u
    return m - v


@njit
def _to_marker(Hinv, ux, uy):
    w = Hinv[2, 0] * ux + Hinv[2, 1] * uy + Hinv[2, 2]
    return (Hinv[0, 0] * ux + Hinv[0, 1] * uy + Hinv[0, 2]) / w, (Hinv[1, 0] * ux + Hinv[1, 1] * uy + Hinv[1, 2]) / w


@njit
def _table_group(table, u, v):
    n = table.shape[0]
    iu = int(math.floor((u + 1.0) / TABLE_STEP))
    iv = int(math.floor((v + 1.0) / TABLE_STEP))
    if iu < 0 or iv < 0 or iu >= n or iv >= n:
        return -1
    return table[iu, iv]


@njit
def group_areas(table, G):
    """(G,) the area (square modules) of each group's region in a group table."""
    out = np.zeros(G)
    for i in range(table.shape[0]):
        for j in range(table.shape[1]):
            if table[i, j] >= 0:
                out[table[i, j]] += TABLE_STEP * TABLE_STEP
    return out


@njit
def row_span(poly, r, c0, c1):
    """The columns [lo, hi) of row r that the closed polygon poly (P,2) px covers, widened by a pixel each
    side and clipped to [c0, c1); (0, 0) when the row misses it."""
    xmin, xmax = np.inf, -np.inf
    P = poly.shape[0]
    for i in range(P):
        x1, y1 = poly[i, 0], poly[i, 1]
        x2, y2 = poly[(i + 1) % P, 0], poly[(i + 1) % P, 1]
        if (y1 <= r < y2) or (y2 <= r < y1):
            x = x1 + (r - y1) * (x2 - x1) / (y2 - y1)
            xmin, xmax = min(xmin, x), max(xmax, x)
    if xmin > xmax:
        return 0, 0
    lo = max(c0, int(math.floor(xmin)) - 1)
    hi = min(c1, int(math.ceil(xmax)) + 2)
    return lo, max(lo, hi)


@njit(inline="always")
def blur_class(r, c):
    """The blur class of the pixel at row r, column c: its site in a 2 x 2 colour filter mosaic. A
    demosaiced pixel's grey level mixes the channel its site measured with neighbours' interpolated ones,
    so each of the four sites sees an edge through its own blur (bilinear demosaicing: variances 0.11-0.59
    px^2 on top of the lens's); one blur for all moves the fitted edge by 0.01-0.02 px."""
    return (r & 1) * 2 + (c & 1)


@njit
def scan_box(rx, ry, gray, fx, Hinv, box, poly, wide, strides, m, mod_px, X, Y, V, Q):
    """The pixels of a marker's box whose marker coordinates (through Hinv) fall where ``wide`` (the marker's
    group table with widened windows, so that later passes' small moves stay inside it) holds a group,
    every strides[g]-th along group g's edge (big edges need not all their pixels): X, Y (undistorted px),
    V (grey level) and Q (its blur class: ``blur_class`` of its row and column). Only the columns of each
    row inside ``poly`` (P,2) px are looked at: the image of the table's square, half the box of a turned
    marker. Returns the count written."""
    p = 0
    for r in range(box[2], box[3]):
        c_lo, c_hi = row_span(poly, float(r), box[0], box[1])
        for c in range(c_lo, c_hi):
            ux = rx[r, c] * fx
            uy = ry[r, c] * fx
            u, v = _to_marker(Hinv, ux, uy)
            g = _table_group(wide, u, v)
            if g == -1:
                continue
            if g >= 0 and strides[g] > 1 and int(_along(g, u, v, m) * mod_px) % strides[g] != 0:
                continue
            X[p] = ux
            Y[p] = uy
            V[p] = gray[r, c]
            Q[p] = blur_class(r, c)
            p += 1
    return p


@njit
def classify_points(X, Y, n, Hinv, table, m, Gr, B):
    """The edge group of each of the first n candidate pixels (``table`` at its marker coordinates through
    Hinv; -1 for none) into Gr, and its position along that group's side (modules) into B."""
    for i in range(n):
        u, v = _to_marker(Hinv, X[i], Y[i])
        g = _table_group(table, u, v)
        Gr[i] = g
        B[i] = _along(g, u, v, m) if g >= 0 else 0.0


@njit
def bucket(X, Y, V, Q, Gr, B, n, G, max_pixels, mod_px):
    """The selected pixels grouped by edge, and within an edge by blur class (contiguous), edges over
    ``max_pixels`` thinned to every k-th pixel along the edge (all across it: the profile stays whole).
    Returns (x, y, v, starts (G,N_BLUR), counts (G,N_BLUR))."""
    cnt = np.zeros(G, np.int64)
    for i in range(n):
        if Gr[i] >= 0:
            cnt[Gr[i]] += 1
    stride = np.ones(G, np.int64)
    for g in range(G):
        if cnt[g] > max_pixels:
            stride[g] = int(math.ceil(cnt[g] / max_pixels))
    keep = np.zeros(n, np.bool_)
    cnt4 = np.zeros((G, N_BLUR), np.int64)
    for i in range(n):
        g = Gr[i]
        if g >= 0 and (stride[g] == 1 or int(B[i] * mod_px) % stride[g] == 0):
            keep[i] = True
            cnt4[g, Q[i]] += 1
    starts = np.zeros((G, N_BLUR), np.int64)
    acc = 0
    for g in range(G):
        for k in range(N_BLUR):
            starts[g, k] = acc
            acc += cnt4[g, k]
    x, y, v = np.empty(acc), np.empty(acc), np.empty(acc)
    off = starts.copy()
    for i in range(n):
        if keep[i]:
            g, k = Gr[i], Q[i]
            j = off[g, k]
            x[j], y[j], v[j] = X[i], Y[i], V[i]
            off[g, k] = j + 1
    return x, y, v, starts, cnt4
