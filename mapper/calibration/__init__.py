"""Camera calibration: the ChArUco board and its file (``board``), its printable PDF (``board_pdf``), the
calibration (``calibrate``) and the ``ram board`` / ``ram calibrate`` commands (``calibrate_cmd``)."""
