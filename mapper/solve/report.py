"""Pictures of a measured map, written by ``ram map --report``: the map in 3D at true scale coloured by each
marker's deviation from the design, the unfolded net of the target with the deviations as colours and
in-plane arrows (reads at a glance, where a 3D view with x20 deviations looked twisted), the residuals with
each marker's observation count, which markers were seen together, and a page with every marker's figures.
"""

from __future__ import annotations

import numpy as np

from ramdesign.markermap import deviations, marker_normal
from ramdesign.report_pages import pyplot, table_page

DEV_CMAP = "viridis"
TOP_ELEVATION_DEG = 67.5      # faces whose normal rises above this are the top, unfolded above the +x face


def _deviations_mm(mapped: dict, design: dict | None) -> dict[int, float]:
    """Per marker: the centre offset from the design, mm (the figure map.json records)."""
    if design is None:
        return {}
    return {m: d["offset_mm"] for m, d in deviations(mapped, design).items()}


def map_figure(mapped: dict[int, np.ndarray], design: dict[int, np.ndarray] | None):
    """3D view at true scale, equal axes: each marker filled in the colour of its deviation from the design."""
    plt = pyplot()
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    dev = _deviations_mm(mapped, design)
    norm = Normalize(0, max(dev.values()) if dev else 1)
    cmap = colormaps[DEV_CMAP]
    fig = plt.figure(figsize=(7.5, 6.5))
    ax = fig.add_subplot(111, projection="3d")
    polys, colours = [], []
    for mid, c in mapped.items():
        c = c * 1000.0
        polys.append(c)
        colours.append(cmap(norm(dev[mid])) if mid in dev else (0.55, 0.7, 0.9, 1))
        ax.scatter(*c[0], color="tab:red", s=10, zorder=4)
        ax.text(*(c.mean(axis=0) + 8 * marker_normal(c)), str(mid), fontsize=8, ha="center", zorder=5,
                bbox=dict(boxstyle="round,pad=0.15", fc="white", ec="none", alpha=0.8))
    # one collection: matplotlib orders its faces by depth, separate ones are drawn in the order given
    ax.computed_zorder = False                         # the ids and dots stay on top of the faces
    ax.add_collection3d(Poly3DCollection(polys, facecolors=colours, edgecolor="k", linewidths=0.6, zorder=1))
    allp = np.vstack(list(mapped.values())) * 1000
    half = np.ptp(allp, axis=0).max() / 2 * 1.05
    mid = (allp.max(axis=0) + allp.min(axis=0)) / 2
    for setlim, m in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), mid):
        setlim(m - half, m + half)
    ax.set_box_aspect((1, 1, 1))                       # equal axes: coplanar markers look coplanar
    ax.set_xlabel("x, mm", labelpad=6)
    ax.set_ylabel("y, mm", labelpad=6)
    ax.set_zlabel("z, mm", labelpad=10)
    ax.tick_params(labelsize=7)
    ax.view_init(elev=25, azim=-60)
    if dev:
        sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
        fig.colorbar(sm, ax=ax, shrink=0.6, pad=0.12, label="deviation from the design (centre offset), mm")
        title = "measured map, true scale, in the RAM frame: each marker coloured by its deviation"
    else:
        title = "measured map, true scale (no --design: in the frame of its most seen marker)"
    ax.set_title(title + "\n(red dot: the marker's top-left corner)", fontsize=9)
    return fig


def _net_axes(n: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The unfolding of a face with outward normal ``n``: its net x and y directions in 3D and its place in
    the net in units of the face pitch (azimuth / 45 deg, elevation / 45 deg; the top above the +x face)."""
    el = np.degrees(np.arcsin(np.clip(n[2], -1, 1)))
    if el > TOP_ELEVATION_DEG:
        up = np.array([-1.0, 0.0, 0.0])                # unfolded above the +x face: "up" the net is -x
        X, Y = 0.0, 2.0
    else:
        up = np.array([0.0, 0.0, 1.0])
        az = (np.degrees(np.arctan2(n[1], n[0])) + 202.5) % 360 - 202.5       # the band from -202.5 deg on
        X, Y = az / 45.0, round(el / 45.0)
    ny = up - n * (up @ n)
    ny /= np.linalg.norm(ny)
    return np.cross(ny, n), ny, X, Y


def _round_down_125(x: float) -> float:
    """The largest of 1, 2, 5, 10, 20, 50 ... not above ``x``."""
    e = 10.0 ** np.floor(np.log10(x))
    return float(max(k * e for k in (1, 2, 5) if k * e <= x))


def net_figure(mapped: dict[int, np.ndarray], design: dict[int, np.ndarray], exaggerate: float | None = None):
    """The target unfolded flat: each designed marker square (grey outline) filled in the colour of its
    deviation, an arrow for its in-plane offset (exaggerated, the scale in the title), its out-of-plane
    offset and its turn about the normal as text."""
    plt = pyplot()
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from matplotlib.patches import Polygon

    from ramdesign.transforms import r_from_R, rigid_fit

    common = [m for m in sorted(mapped) if m in design]
    dev = _deviations_mm(mapped, design)
    side_mm = float(np.mean([np.linalg.norm(design[m][1] - design[m][0]) for m in common]) * 1000)
    pitch = side_mm * 1.25
    vmax = max(dev.values())
    if exaggerate is None:                              # the largest arrow about half a marker side
        exaggerate = _round_down_125(float(np.clip(0.5 * side_mm / max(vmax, 1e-6), 1, 1e5)))
    norm, cmap = Normalize(0, vmax), colormaps[DEV_CMAP]
    fig, ax = plt.subplots(figsize=(11, 4.8))
    for m in common:
        d, c = design[m] * 1000, mapped[m] * 1000
        n = marker_normal(d)
        ex, ey, X, Y = _net_axes(n)
        ctr = d.mean(axis=0)
        at = np.array([X, Y]) * pitch
        quad = np.array([[(p - ctr) @ ex, (p - ctr) @ ey] for p in d]) + at
        ax.add_patch(Polygon(quad, closed=True, facecolor=cmap(norm(dev[m])), edgecolor="0.4", lw=0.8))
        off = c.mean(axis=0) - ctr
        arrow = np.array([off @ ex, off @ ey]) * exaggerate
        ax.annotate("", xy=at + arrow, xytext=at, arrowprops=dict(arrowstyle="-|>", color="white", lw=1.6,
                                                                 shrinkA=0, shrinkB=0))
        turn = float(np.degrees(r_from_R(rigid_fit(d, c)[:3, :3]) @ n))
        light = norm(dev[m]) > 0.6
        col = "black" if light else "white"
        ax.text(*(at + [0, 0.36 * side_mm]), f"{m}", ha="center", va="center", fontsize=10, weight="bold", color=col)
        ax.text(*(at - [0, 0.25 * side_mm]), f"{dev[m]:.3f} mm\nout {off @ n:+.3f} mm\nturn {turn:+.3f} deg",
                ha="center", va="center", fontsize=6.5, color=col)
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.margins(0.03)
    ax.set_xlabel("around the target (azimuth of the face normal, 45 deg per band face), mm on the net")
    ax.set_ylabel("up the target, mm on the net")
    sm = plt.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=ax, shrink=0.7, label="deviation from the design (centre offset), mm")
    ax.set_title(f"as-built deviation of each marker on the unfolded target, seen from outside\ncolour: centre "
                 f"offset; white arrow: in-plane offset x{exaggerate:g}; 'out': along the normal; 'turn': about it",
                 fontsize=9)
    fig.tight_layout()
    return fig


def residual_figure(residuals_px: np.ndarray, marker_wrms: dict[int, float], marker_obs: dict[int, int]):
    """All corners' residuals, and each marker's weighted RMS with the frames it was used in."""
    plt = pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 3.9))
    lim = np.quantile(residuals_px, 0.99)
    a.hist(np.minimum(residuals_px, lim), bins=60, color="tab:blue")
    a.set_yscale("log")                                # refined corners by the thousand, unrefined by the ten
    a.set_xlabel("corner reprojection residual, px (the last bin holds the top 1 %)")
    a.set_ylabel("corners (log scale)")
    a.set_title(f"all corners: median {np.median(residuals_px):.4f} px, {len(residuals_px)} corners", fontsize=9)
    ids = sorted(marker_wrms)
    vals = np.array([marker_wrms[i] for i in ids])
    typical = float(np.median(vals))
    bars = b.bar([str(i) for i in ids], vals, color=["tab:red" if v > 2 * typical else "tab:orange" for v in vals])
    for bar, i in zip(bars, ids):
        b.text(bar.get_x() + bar.get_width() / 2, bar.get_height(), str(marker_obs[i]), ha="center", va="bottom",
               fontsize=6.5)
    b.axhline(2 * typical, color="0.5", lw=0.8, ls="--")
    b.set_xlabel("marker id (number on the bar: frames it was used in)")
    b.set_ylabel("weighted RMS residual, px")
    b.set_title("per marker, residuals weighted by their corner noise\n"
                "red: above twice the median (dashed): a lifted or bent sticker fits worse", fontsize=8.5)
    fig.tight_layout()
    return fig


def covisibility_figure(ids: list[int], covisible: dict[tuple[int, int], int]):
    plt = pyplot()
    n = len(ids)
    M = np.zeros((n, n))
    ix = {m: i for i, m in enumerate(ids)}
    for (a, b), k in covisible.items():
        M[ix[a], ix[b]] = M[ix[b], ix[a]] = k
    fig, ax = plt.subplots(figsize=(5.5, 4.8))
    im = ax.imshow(M, cmap="viridis")
    ax.set_xticks(range(n), [str(i) for i in ids], fontsize=7)
    ax.set_yticks(range(n), [str(i) for i in ids], fontsize=7)
    ax.set_xlabel("marker id")
    ax.set_ylabel("marker id")
    ax.set_title("frames in which two markers were seen together\n(a pair never seen together is tied only "
                 "through others)", fontsize=9)
    fig.colorbar(im, ax=ax, label="frames")
    fig.tight_layout()
    return fig


def marker_table(mapped: dict, design: dict | None, marker_rms: dict[int, float], marker_wrms: dict[int, float],
                 marker_obs: dict[int, int], sigma_mm: dict[int, float]):
    """A page of every marker's figures, the numbers behind the pictures."""
    dev = _deviations_mm(mapped, design)
    rows = [[m, marker_obs.get(m, ""), f"{marker_rms[m]:.4f}", f"{marker_wrms[m]:.4f}", f"{2 * sigma_mm[m]:.4f}",
             f"{dev[m]:.4f}" if m in dev else "-"] for m in sorted(mapped)]
    return table_page("per-marker figures of the map",
                      ["marker", "frames\nused", "RMS residual\npx", "weighted\nRMS px", "2-sigma\ncorner mm",
                       "deviation\nmm"], rows,
                      note="RMS residual: of the raw corner residuals (unrefined detections make it large); weighted: "
                           "each scaled by its corner noise, in px of a refined corner; 2-sigma: the corners' "
                           "uncertainty per axis from the bundle adjustment; deviation: the centre's offset from "
                           "the design (with --design).")
