"""The one owner of the toolkit's report files: matplotlib set up for files (no display), a page that
carries a table of numbers, and a report folder's PNGs plus the PDF that holds them. ``ram map``,
``ram calibrate``, ``ram check`` and ``ram demo`` write their reports through it, so every PDF page that shows
a figure also shows its numbers.
"""

from __future__ import annotations

from pathlib import Path

A4_IN = (8.27, 11.69)
PNG_DPI = 130


def pyplot():
    """matplotlib.pyplot on the Agg backend (reports are files; there may be no display)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def table(ax, columns: list[str], rows: list[list], *, title: str | None = None, fontsize: float = 8.5,
          col_widths: list[float] | None = None) -> None:
    """Draw ``rows`` (already formatted strings, or numbers) as a table filling ``ax``."""
    ax.axis("off")
    t = ax.table(cellText=[[str(c) for c in r] for r in rows], colLabels=columns, loc="upper center",
                 cellLoc="right", colLoc="right", colWidths=col_widths)
    t.auto_set_font_size(False)
    t.set_fontsize(fontsize)
    t.scale(1, 1.25)
    lines = max(str(c).count("\n") + 1 for c in columns)
    for (r, _), cell in t.get_celld().items():
        cell.set_edgecolor("0.8")
        if r == 0:
            cell.set_text_props(weight="bold")
            cell.set_facecolor("0.93")
            cell.set_height(cell.get_height() * lines)
    if title:
        ax.set_title(title, fontsize=9, loc="left")


def table_page(title: str, columns: list[str], rows: list[list], *, note: str | None = None):
    """An A4 page of one table (long tables get smaller type), with a sentence under the title."""
    plt = pyplot()
    fig = plt.figure(figsize=A4_IN)
    fig.text(0.07, 0.955, title, fontsize=12, weight="bold")
    if note:
        fig.text(0.07, 0.93, note, fontsize=8.5, va="top", wrap=True)
    ax = fig.add_axes([0.07, 0.05, 0.86, 0.85])
    table(ax, columns, rows, fontsize=8.5 if len(rows) <= 40 else 7)
    return fig


def figure_page(title: str, fig, columns: list[str], rows: list[list], *, note: str | None = None):
    """An A4 page: the title, ``fig`` across the page (rendered at 200 dpi) and its numbers as a table below."""
    import io

    plt = pyplot()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=200)
    buf.seek(0)
    img = plt.imread(buf)
    page = plt.figure(figsize=A4_IN)
    page.text(0.07, 0.955, title, fontsize=12, weight="bold")
    top = 0.935
    if note:
        page.text(0.07, top, note, fontsize=8.5, va="top", wrap=True)
        top -= 0.05
    w = 0.86
    h = min(w * A4_IN[0] / A4_IN[1] * img.shape[0] / img.shape[1], 0.55)
    ax = page.add_axes([0.07, top - h, w, h])
    ax.imshow(img, interpolation="lanczos")
    ax.axis("off")
    table(page.add_axes([0.07, 0.04, w, top - h - 0.07]), columns, rows, fontsize=8.5 if len(rows) <= 25 else 7)
    return page


def write_report(folder: Path, pdf_name: str, pages: list[tuple]) -> None:
    """Write a report folder (a staging folder): each page is ``(png_name or None, fig)`` or
    ``(png_name, fig, (title, columns, rows, note))``; a named figure is also ``<png_name>.png``, and a
    figure with a table goes into ``pdf_name`` on one page with its numbers."""
    plt = pyplot()
    from matplotlib.backends.backend_pdf import PdfPages

    with PdfPages(Path(folder) / pdf_name) as pdf:
        for name, fig, *numbers in pages:
            if name:
                fig.savefig(Path(folder) / f"{name}.png", dpi=PNG_DPI)
            if numbers:
                title, columns, rows, note = numbers[0]
                page = figure_page(title, fig, columns, rows, note=note)
                pdf.savefig(page)
                plt.close(page)
            else:
                pdf.savefig(fig)
            plt.close(fig)
