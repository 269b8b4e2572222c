"""Pictures of a measured map: a 3D view with exaggerated as-built deviations, the residual histogram, and
which markers were seen together; written as PNGs and one PDF."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _exaggerated(design: np.ndarray, mapped: np.ndarray, k: float) -> np.ndarray:
    """The design marker moved by k times the rigid motion that takes it onto the mapped one."""
    from ramdesign.transforms import R_from_r, r_from_R, rigid_fit

    T = rigid_fit(design, mapped)
    c = design.mean(axis=0)
    R = R_from_r(k * r_from_R(T[:3, :3]))
    shift = k * (mapped.mean(axis=0) - c)
    return (design - c) @ R.T + c + shift


def map_figure(mapped: dict[int, np.ndarray], design: dict[int, np.ndarray] | None, exaggerate: float = 20.0):
    """3D view: mapped markers (blue), design (grey), each marker's rigid deviation ``exaggerate`` x larger."""
    plt = _plt()
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(111, projection="3d")
    for mid, c in mapped.items():
        c = c * 1000.0
        shown = c
        if design is not None and mid in design:
            d = design[mid] * 1000.0
            shown = _exaggerated(d, c, exaggerate)
            ax.plot(*np.vstack([d, d[:1]]).T, color="0.7", lw=1)
        ax.plot(*np.vstack([shown, shown[:1]]).T, color="tab:blue", lw=1.5)
        ax.scatter(*shown[0], color="tab:red", s=8)
        ax.text(*shown.mean(axis=0), str(mid), fontsize=8)
    ax.set_xlabel("x mm")
    ax.set_ylabel("y mm")
    ax.set_zlabel("z mm")
    title = "measured map (red dot: top-left corner)"
    if design is not None:
        title += f"\nblue: measured, deviations from the design (grey) x{exaggerate:g}"
    ax.set_title(title, fontsize=9)
    allp = np.vstack(list(mapped.values())) * 1000
    span = np.ptp(allp, axis=0).max() / 2
    mid = allp.mean(axis=0)
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(mid[2] - span, mid[2] + span)
    return fig


def residual_figure(residuals_px: np.ndarray, marker_rms: dict[int, float]):
    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(9, 3.5))
    a.hist(residuals_px, bins=60, color="tab:blue")
    a.set_xlabel("corner reprojection residual, px")
    a.set_ylabel("corners")
    a.set_title(f"RMS {np.sqrt(np.mean(residuals_px ** 2)):.4f} px, {len(residuals_px)} corners", fontsize=9)
    ids = sorted(marker_rms)
    b.bar([str(i) for i in ids], [marker_rms[i] for i in ids], color="tab:orange")
    b.set_xlabel("marker id")
    b.set_ylabel("RMS residual, px")
    b.set_title("per marker (a loose or misplaced sticker stands out)", fontsize=9)
    fig.tight_layout()
    return fig


def covisibility_figure(ids: list[int], covisible: dict[tuple[int, int], int]):
    plt = _plt()
    n = len(ids)
    M = np.zeros((n, n))
    ix = {m: i for i, m in enumerate(ids)}
    for (a, b), k in covisible.items():
        M[ix[a], ix[b]] = M[ix[b], ix[a]] = k
    fig, ax = plt.subplots(figsize=(5, 4.5))
    im = ax.imshow(M, cmap="viridis")
    ax.set_xticks(range(n), [str(i) for i in ids], fontsize=7)
    ax.set_yticks(range(n), [str(i) for i in ids], fontsize=7)
    ax.set_title("frames in which two markers were seen together", fontsize=9)
    fig.colorbar(im, ax=ax)
    fig.tight_layout()
    return fig


def write_report(folder: Path, figures: dict[str, object]) -> None:
    """Each figure as ``<name>.png`` and all of them in ``report.pdf`` (``folder`` is a staging folder)."""
    plt = _plt()
    from matplotlib.backends.backend_pdf import PdfPages

    with PdfPages(folder / "report.pdf") as pdf:
        for name, fig in figures.items():
            fig.savefig(folder / f"{name}.png", dpi=110)
            pdf.savefig(fig)
            plt.close(fig)
