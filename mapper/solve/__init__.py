"""From detections to a marker map: the initial pose graph (``pose_graph``), sparse bundle adjustment
(``bundle``), the mapping pipeline with its uncertainties (``mapping``), the ``ram map`` command (``map_cmd``)
and its pictures (``report``)."""
