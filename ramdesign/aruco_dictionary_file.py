"""ArUco's custom dictionary files: how a map in a dictionary the ArUco library does not know by name (OpenCV's
DICT_6X6_250, say) still loads there.

The ArUco library (``aruco::Dictionary::loadFromFile``) reads ``aruco_bc_dict`` as a predefined name (ARUCO,
ARUCO_MIP_36h12, TAG36h11, ...) or else as the path of a text file::

    name DICT_6X6_250
    nbits 36
    101101001011...      one line per marker, in id order: nbits characters, '1' a white cell,
    ...                  the cells row by row from the top-left one (ArUco's bit nbits-1)

This module owns that format: it writes OpenCV's dictionaries in it and reads it back, checking every code
against OpenCV's. The cell order was taken from ArUco's own ``getMarkerImage_id`` (bit 0 is the bottom-right
cell) and is tested by decoding OpenCV's marker images through a file this module wrote.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .dictionaries import MarkerDictionary, resolve_dictionary
from .errors import UserError
from .userfiles import read_text


def needs_file(d: MarkerDictionary) -> bool:
    """True if the ArUco library does not know ``d`` by name (its map must name a dictionary file)."""
    return d.file_name == d.cv_name


def cells(d: MarkerDictionary) -> np.ndarray:
    """(n, bits, bits) uint8, 1 for a white cell: every marker of OpenCV's dictionary ``d`` in id order."""
    import cv2

    cvd = d.cv_dictionary()
    return np.array([cv2.aruco.Dictionary.getBitsFromByteList(cvd.bytesList[i:i + 1], d.marker_bits)
                     for i in range(d.n_markers)], np.uint8)


def to_text(d: MarkerDictionary) -> str:
    """The dictionary file of OpenCV's dictionary ``d``."""
    lines = [f"name {d.cv_name}", f"nbits {d.marker_bits ** 2}"]
    lines += ["".join("1" if b else "0" for b in m.ravel()) for m in cells(d)]
    return "\n".join(lines) + "\n"


def parse(text: str, source: str) -> tuple[str, int, list[str]]:
    """(name, nbits, one bit string per marker) of a dictionary file; UserError if it is not one."""
    lines = [ln.strip() for ln in text.splitlines()]
    if len(lines) < 3 or not lines[0].startswith("name ") or not lines[1].startswith("nbits "):
        raise UserError(f"{source}: not an ArUco dictionary file (it starts with 'name ...' and 'nbits ...')")
    name = lines[0].split(None, 1)[1].strip()
    try:
        nbits = int(lines[1].split(None, 1)[1])
    except ValueError:
        raise UserError(f"{source}: nbits {lines[1].split(None, 1)[1]!r} is not a number") from None
    codes = [ln for ln in lines[2:] if len(ln) == nbits and set(ln) <= {"0", "1"}]
    if not codes:
        raise UserError(f"{source}: no marker codes of {nbits} bits")
    return name, nbits, codes


def load(path: Path) -> MarkerDictionary:
    """The OpenCV dictionary a dictionary file holds, checked code by code; UserError if its codes are not
    those of the OpenCV dictionary it names."""
    source = str(path)
    name, nbits, codes = parse(read_text(Path(path), "dictionary file", "give the file ram export wrote"), source)
    try:
        d = resolve_dictionary(name)
    except UserError:
        raise UserError(f"{source}: dictionary {name!r} is not one this tool knows") from None
    mine = [s for s in to_text(d).splitlines()[2:]]
    if nbits != d.marker_bits ** 2 or codes != mine[:len(codes)]:
        raise UserError(f"{source}: its codes are not those of {d.cv_name}: a dictionary this tool cannot decode")
    return d


def decode(image_cells: np.ndarray, codes: list[str]) -> tuple[int, int] | None:
    """(id, quarter turns) of a marker's cells (bits, bits; 1 white) in a dictionary file's codes, exact match
    in one of its four rotations; None if none matches."""
    index = {c: i for i, c in enumerate(codes)}
    m = np.asarray(image_cells).astype(bool)
    for turns in range(4):
        key = "".join("1" if b else "0" for b in np.rot90(m, -turns).ravel())
        if key in index:
            return index[key], turns
    return None
