"""The plain OpenCV script a user would write instead of ``ram estimate``: the whole-command baseline.

Reads the video with cv2.VideoCapture, detects with ArUco's sub-pixel corners, SQPnP on all the map's
corners in view, then solvePnPRefineLM, and writes one CSV row a frame (frame, markers, pose). Only OpenCV
and numpy, the map read with cv2.FileStorage: nothing of this project is imported, so its start-up is
what a plain script costs.

    python bench/opencv_estimate.py VIDEO --map map.yml --camera camera.yml --out poses.csv
"""

from __future__ import annotations

import argparse
import csv

import cv2
import numpy as np


def load_map(path: str):
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_READ)
    name = fs.getNode("aruco_bc_dict").string()
    markers = fs.getNode("aruco_bc_markers")
    corners = {}
    for i in range(markers.size()):
        m = markers.at(i)
        c = m.getNode("corners")
        corners[int(m.getNode("id").real())] = np.array([[c.at(j).at(q).real() for q in range(3)]
                                                         for j in range(c.size())], float)
    fs.release()
    return name, corners


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("video")
    ap.add_argument("--map", required=True)
    ap.add_argument("--camera", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    name, corners = load_map(args.map)
    fs = cv2.FileStorage(args.camera, cv2.FILE_STORAGE_READ)
    K, dist = fs.getNode("camera_matrix").mat(), fs.getNode("distortion_coefficients").mat()
    fs.release()
    key = name.upper() if name.upper().startswith("DICT_") else "DICT_" + name.upper()
    dictionary = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, "DICT_ARUCO_ORIGINAL" if key == "DICT_ARUCO"
                                                           else key))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(dictionary, params)
    cap = cv2.VideoCapture(args.video)
    with open(args.out, "w", newline="") as fh:
        out = csv.writer(fh)
        out.writerow(["frame", "n_markers", "tx_m", "ty_m", "tz_m", "rx", "ry", "rz"])
        k = 0
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            gray = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
            c, ids, _ = det.detectMarkers(gray)
            row = [k, 0, "", "", "", "", "", ""]
            if ids is not None:
                use = [(cc.reshape(4, 2), int(i)) for cc, i in zip(c, ids.ravel()) if int(i) in corners]
                if use:
                    obj = np.vstack([corners[i] for _, i in use])
                    img = np.vstack([cc for cc, _ in use])
                    ok, rv, tv = cv2.solvePnP(obj, img, K, dist, flags=cv2.SOLVEPNP_SQPNP)
                    if ok:
                        rv, tv = cv2.solvePnPRefineLM(obj, img, K, dist, rv, tv)
                        row = [k, len(use), *tv.ravel(), *rv.ravel()]
            out.writerow(row)
            k += 1


if __name__ == "__main__":
    main()
