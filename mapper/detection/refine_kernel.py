"""The corner refinement of a frame in one compiled call (numba): for every marker, its candidate pixels
scanned once, then passes of select, fit, check and solve until its corners settle (``corners.py`` says
what and why; the pieces are ``edge_groups``, ``edgefit_kernel`` and ``homography_kernel``).
"""

from __future__ import annotations

import math

import numpy as np

from mapper.detection import edge_groups, edgefit_kernel, homography_kernel
from mapper.detection.edge_groups import N_BLUR, TABLE_STEP, bucket, classify_points, marker_line, scan_box
from mapper.detection.edgefit_kernel import NP, fit_edges, levels, line_statistics
from mapper.detection.homography_kernel import corner_covariance, corners_of, homography_solve
from mapper import small_linalg
from mapper.jit import njit
from mapper.small_linalg import inv3

DEPS = (edge_groups, edgefit_kernel, homography_kernel, small_linalg)
NO_SCANS = (np.zeros(0), np.zeros(0), np.zeros(0), np.zeros(0, np.int64), np.zeros(1, np.int64),
            np.zeros(0, np.int64))   # ``refine_frame``'s scans when it is to scan each marker itself
LEVEL_SIGMAS = 3.0      # an edge's levels are off the outer edges' only beyond this many of its own standard deviations


@njit(inline="always", deps=DEPS)
def _image_line(Hinv, side, k, m):
    """The marker line of edge (side, k) in undistorted px through H (its inverse Hinv): (l0, l1, l2) scaled
    so that (l0, l1) is the unit normal (the fit's theta), with l0 x + l1 y + l2 = 0 on the line."""
    L0, L1, L2 = marker_line(side, k, m)
    l0 = Hinv[0, 0] * L0 + Hinv[1, 0] * L1 + Hinv[2, 0] * L2
    l1 = Hinv[0, 1] * L0 + Hinv[1, 1] * L1 + Hinv[2, 1] * L2
    l2 = Hinv[0, 2] * L0 + Hinv[1, 2] * L1 + Hinv[2, 2] * L2
    nn = math.sqrt(l0 * l0 + l1 * l1)
    return l0 / nn, l1 / nn, l2 / nn


@njit(deps=DEPS)
def refine_marker(cX, cY, cV, cQ, nc, H, table, m, mod_px, params, tone_invariant, blur_var, usm, prior,
                  max_pixels, lut, wlut):
    """One marker, one pass over its candidate pixels (cX, cY, cV, the first nc): classify them through the
    marker's ``group_table`` and H, fit the edges (at most ``max_pixels`` each), check them, solve H and the
    tone bias. cV are grey levels; lut, wlut (256,): the level each is fitted as and the square root of its
    weight (a tone curve undone: ``tone_curve``; empty: the grey level, weight 1). params: (min_pixels, reject,
    max_chi2, level_tolerance, the spread of the sides' tone biases times the squared module, px^3);
    blur_var: the blur classes' variances and usm (2,): the camera's unsharp mask
    (``edgefit_kernel.normal_equations``); prior (G,NP-2): each group's levels and log blurs from the pass
    before (NaN: none) to start from. Returns (ok, H, bias (4,), chi2, the corners' covariance (8,8), the
    groups' (a, b, log sigmas) (G,NP-2), the groups' pixels of each blur class (G,N_BLUR), their fits' sums of
    squared residuals (G,)). Each edge's line starts where H puts it, every pass: starting it at its offset
    from H's line in the pass before saved 4 % of the refinement, but moved real webcams' sharp edges (their
    fit's minimum is shallow across a pixel) by 50-400 ppm of perimeter with no gain against the board's
    saddle points (``bench_real.py``), so it was not kept."""
    min_pixels, reject, max_chi2, level_tol = int(params[0]), params[1], params[2], params[3]
    borrow_sd = params[4] / (mod_px * mod_px)
    G = 4 * (m - 1)
    fail = (False, H, np.zeros(4), 0.0, np.zeros((8, 8)), prior, np.zeros((G, N_BLUR), np.int64), np.zeros(G))
    Hinv = inv3(H)
    Gr = np.empty(nc, np.int64)
    B = np.empty(nc)
    classify_points(cX, cY, nc, Hinv, table, m, Gr, B)
    X, Y, V, starts4, cnt4 = bucket(cX, cY, cV, cQ, Gr, B, nc, G, max_pixels, mod_px)
    SW = np.ones(V.shape[0])
    cnt = np.zeros(G, np.int64)
    for g in range(G):
        for k in range(N_BLUR):
            cnt[g] += cnt4[g, k]
    # the groups with enough pixels (all four outer edges are needed)
    ng = 0
    for g in range(G):
        if cnt[g] >= min_pixels and (tone_invariant or g % (m - 1) == 0):
            ng += 1
    gidx = np.zeros(ng, np.int64)
    t = 0
    for g in range(G):
        if cnt[g] >= min_pixels and (tone_invariant or g % (m - 1) == 0):
            gidx[t] = g
            t += 1
    gside = gidx // (m - 1)
    gk = gidx % (m - 1)
    n_outer = 0
    for t in range(ng):
        if gk[t] == 0:
            n_outer += 1
    if n_outer < 4:
        return fail
    st4, ct4 = np.empty((ng, N_BLUR), np.int64), np.empty((ng, N_BLUR), np.int64)
    for t in range(ng):
        st4[t], ct4[t] = starts4[gidx[t]], cnt4[gidx[t]]
    st, ct = st4[:, 0].copy(), cnt[gidx]                   # each group's pixels, all classes
    lo, hi = levels(V, st, ct, 0.15, 0.85)            # on the grey levels: a monotone table keeps the ranks
    if lut.shape[0] > 0:
        for t in range(ng):
            lo[t], hi[t] = lut[int(lo[t])], lut[int(hi[t])]
        for i in range(V.shape[0]):
            code = int(V[i])
            V[i], SW[i] = lut[code], wlut[code]
    P = np.zeros((ng, NP))
    for t in range(ng):
        l0, l1, l2 = _image_line(Hinv, gside[t], gk[t], m)
        P[t, 0] = math.atan2(l1, l0)
        P[t, 1] = -l2
        pr = prior[gidx[t]]
        if math.isfinite(pr[0]):
            P[t, 2:] = pr
        else:
            P[t, 2] = lo[t]
            P[t, 3] = hi[t] - lo[t]
    AA = np.zeros((ng, NP, NP))
    C = fit_edges(X, Y, V, SW, st4, ct4, P, 6, AA, blur_var, usm)
    levels_out = np.full((G, NP - 2), np.nan)
    pixels_out = np.zeros((G, N_BLUR), np.int64)
    cost_out = np.zeros(G)
    for t in range(ng):
        levels_out[gidx[t]] = P[t, 2:]
        pixels_out[gidx[t]] = ct4[t]
        cost_out[gidx[t]] = C[t]
    good = np.zeros(ng, np.bool_)
    for t in range(ng):
        rms = math.sqrt(C[t] / max(ct[t], 1))
        blur = math.exp(np.mean(P[t, 4:]))              # the classes' geometric mean
        good[t] = P[t, 3] > 8.0 and blur < 4.0 and rms < 0.25 * abs(P[t, 3]) and math.isfinite(P[t, 1])
    sd_d, sd_t, cen, sd_lv = line_statistics(X, Y, st, ct, P, C, AA)
    # the four outer edges see the same ink and paper: levels that disagree mean a window off the border. By
    # more than their fits allow: on small, blurred edges the window does not reach the plateaus, and the
    # contrast trades with the blur (real webcams' 3-4 px modules: 80 +- 60 where the others fit 75 +- 2)
    ob = np.zeros(4)
    oa = np.zeros(4)
    t4 = 0
    for t in range(ng):
        if gk[t] == 0:
            if not good[t]:
                return fail
            ob[t4] = P[t, 3]
            oa[t4] = P[t, 2]
            t4 += 1
    b_med, a_med = np.median(ob), np.median(oa)
    for t in range(ng):
        off = (abs(P[t, 3] - b_med) > level_tol * b_med + LEVEL_SIGMAS * sd_lv[t, 1]
               or abs(P[t, 2] - a_med) > level_tol * b_med + LEVEL_SIGMAS * sd_lv[t, 0])
        if off:
            if gk[t] == 0:
                return fail
            good[t] = False
    nrm = np.zeros((ng, 2))
    for t in range(ng):
        nrm[t, 0], nrm[t, 1] = math.cos(P[t, 0]), math.sin(P[t, 0])
    Hn, bias, used, chi2, JtJ = homography_solve(nrm, cen, sd_d, sd_t, good, gside, gk, m, H, 10, reject,
                                                  borrow_sd)
    if not (chi2 <= max_chi2):
        return fail
    if not tone_invariant:
        bias[:] = 0.0
    return True, Hn, bias, chi2, corner_covariance(Hn, JtJ, chi2, m), levels_out, pixels_out, cost_out


@njit(deps=DEPS)
def _scan_marker(rx, ry, gray, fx, H, box, poly, wide, wide_area, mod_px, fine_cap, m, cX, cY, cV, cQ):
    """One marker's candidates into cX, cY, cV, cQ (at least its box's area long): ``scan_box`` through its
    wide table, every edge thinned to about twice the fine passes' cap ``fine_cap``. Returns their count."""
    strides = np.ones(wide_area.shape[0], np.int64)
    for g in range(wide_area.shape[0]):
        expected = wide_area[g] * mod_px * mod_px
        strides[g] = max(1, int(expected / (2.0 * fine_cap)))     # keep about twice the fine cap
    return scan_box(rx, ry, gray, fx, inv3(H), box, poly, wide, strides, m, mod_px, cX, cY, cV, cQ)


@njit(deps=DEPS)
def _passes(cX, cY, cV, cQ, nc, H0, table, m, mod_px, params, tone_invariant, blur_var, usm, caps, settle,
            accept, settle_first, prior0, lut, wlut, unsettled, site_pixels, edge_rss):
    """One scanned marker's passes of ``refine_marker`` (``refine_frame`` says when they stop and when the
    marker counts as refined); site_pixels (G,N_BLUR) and edge_rss (G,) out, its last pass's. Returns (ok, H,
    bias (4,), chi2, covariance (8,8), passes, the edges' levels and log blurs (G,NP-2))."""
    H = H0.copy()
    bias, chi2, cov = np.zeros(4), 0.0, np.zeros((8, 8))
    before = np.zeros((4, 2))
    after = np.zeros((4, 2))
    moved = np.inf
    noise = 0.0
    passes = 0
    prior = prior0.copy()
    for p in range(caps.shape[0]):
        res = refine_marker(cX, cY, cV, cQ, nc, H, table, m, mod_px, params, tone_invariant, blur_var, usm,
                            prior, caps[p], lut, wlut)
        passes = p + 1
        if not res[0]:
            moved = np.inf
            break
        prior = res[5]
        site_pixels[:, :] = res[6]
        edge_rss[:] = res[7]
        corners_of(H, m, before)
        corners_of(res[1], m, after)
        H = res[1]
        bias, chi2, cov = res[2], res[3], res[4]
        moved = 0.0
        for c in range(4):
            moved = max(moved, math.hypot(after[c, 0] - before[c, 0], after[c, 1] - before[c, 1]))
        # a move within twice the corners' own noise is the noise: another pass cannot do better
        sigma = 0.0
        for c in range(8):
            sigma += cov[c, c]
        noise = math.sqrt(sigma / 8.0)
        if (p > 0 and moved < max(settle, 2.0 * noise)) or (p == 0 and moved < settle_first):
            break
    # still moving after the last pass: refined if the moves are within its own noise (small, blurred
    # markers jitter between passes as pixels change windows), else it has not settled on anything; nor
    # has it when they are as large as a detector's own noise, whatever its covariance says (grazing
    # markers of 2.6-3 px modules moved 1-2 px off, reporting 0.2-0.35 px)
    ok = moved < max(accept, min(4.0 * noise, unsettled))
    return ok, H, bias, chi2, cov, passes, prior


@njit(deps=DEPS)
def refine_frame(rx, ry, gray, lut, wlut, fx, Hs, boxes, polys, bank, which, mods, ok, params, tone_invariant,
                 blur_var, usm, caps, settle, accept, settle_first, priors, site_pixels, edge_rss, unsettled, scans):
    """Every marker of a frame: its box scanned once for candidates (its group table with widened windows),
    then passes of ``refine_marker``, pass p using at most caps[p] pixels an edge (a coarse first pass brings
    the windows close), until the corners move less than ``settle`` px or twice their own standard
    deviation, the first pass less than ``settle_first`` px (0 after a detector's corners; a prediction's
    windows are already close, so a small first move is its noise); a marker whose last pass still moved
    ``accept`` px or more, and more than four times its corners' standard deviation or ``unsettled`` px, is
    not refined.

    lut, wlut: as in ``refine_marker``. Hs (n,3,3) start and result; boxes (n,4) and polys (n,P,2) where
    each marker's candidates may lie (``scan_box``); bank = (tables (K,T,T), wide tables (K,T,T), the wide
    tables' group areas (K,G) in module^2, to thin the candidates of big edges): the refiner's tables of
    every marker id it has seen; which (n,) each marker's row in them; ok (n,) in and out; blur_var and usm as
    in ``refine_marker``;
    priors (n,G,NP-2) each marker's edge levels and log blurs to start from (NaN: none; a tracked marker's
    from the frame before), and its result; site_pixels (n,G,N_BLUR) and edge_rss (n,G) out: each edge's
    pixels of each blur class and its fit's sum of squared residuals in the last pass; scans: the markers'
    candidates as ``scan_markers`` found them (with caps[-1] as its ``fine_cap``), or empty (NO_SCANS) to scan
    each box here. Returns (bias (n,4) px, chi2 (n,), corner covariance (n,8,8) undistorted px^2, passes (n,)
    int). One kernel for both, so that a process loads its machine code once (a second kernel of the same
    passes took 60-80 ms to load, about what sharing the scans saves a command)."""
    tables, wides, wide_areas = bank
    sX, sY, sV, sQ, first, count = scans
    n = Hs.shape[0]
    scanned = count.shape[0] == n and n > 0
    m = int(round(tables.shape[1] * TABLE_STEP)) - 2
    bias = np.zeros((n, 4))
    chi2 = np.zeros(n)
    cov = np.zeros((n, 8, 8))
    passes = np.zeros(n, np.int64)
    for i in range(n):
        if not ok[i]:
            continue
        w = which[i]
        if scanned:
            a = first[i]
            nc = count[i]
            cX, cY, cV, cQ = sX[a:a + nc], sY[a:a + nc], sV[a:a + nc], sQ[a:a + nc]
        else:
            box = boxes[i]
            area = (box[1] - box[0]) * (box[3] - box[2])
            cX, cY, cV, cQ = np.empty(area), np.empty(area), np.empty(area), np.empty(area, np.int64)
            nc = _scan_marker(rx, ry, gray, fx, Hs[i], box, polys[i], wides[w], wide_areas[w], mods[i], caps[-1],
                              m, cX, cY, cV, cQ)
        ok[i], Hs[i], bias[i], chi2[i], cov[i], passes[i], priors[i] = _passes(
            cX, cY, cV, cQ, nc, Hs[i], tables[w], m, mods[i], params, tone_invariant, blur_var, usm, caps, settle,
            accept, settle_first, priors[i], lut, wlut, unsettled, site_pixels[i], edge_rss[i])
    return bias, chi2, cov, passes


@njit(deps=DEPS)
def scan_markers(rx, ry, gray, fx, Hs, boxes, polys, bank, which, mods, ok, fine_cap):
    """Every marker's candidates as ``refine_frame`` scans them, one after the other: (x, y, v, q, first (n+1,),
    count (n,)), marker i's at first[i]..first[i]+count[i], for ``refine_frame`` to refine under several
    edge models (the sharpening and pixel-site estimates refine one frame's markers under up to 17, and the
    scan, the same for all, was 45 % of their time)."""
    tables, wides, wide_areas = bank
    n = Hs.shape[0]
    m = int(round(tables.shape[1] * TABLE_STEP)) - 2
    first = np.zeros(n + 1, np.int64)
    for i in range(n):
        area = (boxes[i, 1] - boxes[i, 0]) * (boxes[i, 3] - boxes[i, 2]) if ok[i] else 0
        first[i + 1] = first[i] + area
    cX, cY, cV, cQ = np.empty(first[n]), np.empty(first[n]), np.empty(first[n]), np.empty(first[n], np.int64)
    count = np.zeros(n, np.int64)
    for i in range(n):
        if ok[i]:
            a, b = first[i], first[i + 1]
            w = which[i]
            count[i] = _scan_marker(rx, ry, gray, fx, Hs[i], boxes[i], polys[i], wides[w], wide_areas[w], mods[i],
                                    fine_cap, m, cX[a:b], cY[a:b], cV[a:b], cQ[a:b])
    return cX, cY, cV, cQ, first, count
