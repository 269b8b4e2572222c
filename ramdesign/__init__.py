"""ramdesign: the RAM target itself (geometry, CAD, printable sheets, the marker-map type and its files).

Nothing here imports OpenCV-heavy or CAD modules at package import time; submodules load what they need.
"""

__version__ = "0.2.0"
