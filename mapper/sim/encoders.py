"""The simulator's video encoders: MJPEG in an AVI (every frame its own JPEG, as USB webcams send it) and
H.264 in an MP4 (what phones, action cameras and many webcams record).

Why H.264 too: it is not a per-frame JPEG. Its frames are predicted from the frames before them, moved by
motion vectors of a quarter pixel and corrected by a coarsely quantised residual, and an in-loop filter
smooths the edges of its 4 x 4 and 8 x 8 blocks, so its errors are correlated along an edge, across a
marker and from frame to frame, where a JPEG's are fresh in every frame. Measured on the webcam profile's
450-frame orbit and stations (bench/bench_codec.py, docs/benchmarks.md): at CRF 18 / 23 / 28 (8.1 / 2.3 / 1.1
Mbit/s at 720p) the refined corners 0.057 / 0.100 / 0.156 px RMS (0.031 through MJPEG) and within their
reported 2 sigma 73 / 52 / 37 %, while the maps (0.0051 / 0.0100 / 0.0130 mm) and their covariance (100 %)
hold. PyAV carries libx264 in its wheels (OpenCV's own FFmpeg has no H.264 encoder).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ramdesign.errors import UserError

H264_PRESET = "medium"     # libx264's default: what a camera's encoder roughly matches in quality per bit


def video_name(h264_crf: int | None) -> str:
    """The simulated video's file name: ``video.mp4`` for H.264, else ``video.avi`` (MJPEG)."""
    return "video.avi" if h264_crf is None else "video.mp4"


def jfif_i420(bgr: np.ndarray) -> np.ndarray:
    """(H*3/2, W) uint8 planar 4:2:0 YCbCr of a BGR frame (H, W even), full range BT.601 as a JPEG's: its luma
    is OpenCV's grey of the frame, so a decoder's grey is the MJPEG path's up to the codec's loss (losslessly
    coded, within 2 grey levels and 0.7 on average through the 4:2:0 chroma)."""
    import cv2

    ycc = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)
    h, w = bgr.shape[:2]
    cb, cr = (cv2.resize(ycc[..., c], (w // 2, h // 2), interpolation=cv2.INTER_AREA) for c in (2, 1))
    return np.concatenate([ycc[..., 0], cb.reshape(h // 4, w), cr.reshape(h // 4, w)])


class VideoEncoder:
    """Frames (H,W,3) BGR uint8 into ``path``: MJPEG at ``jpeg_quality``, or H.264 (libx264, yuv420p) at
    constant rate factor ``h264_crf`` when given (full range, ``jfif_i420``). ``write`` a frame at a time, then
    ``close``."""

    def __init__(self, path: Path, size: tuple[int, int], fps: float, *, jpeg_quality: int,
                 h264_crf: int | None = None):
        self.h264 = h264_crf is not None
        w, h = size
        if self.h264:
            import av

            if w % 2 or h % 2:
                raise UserError(f"H.264 (--h264-crf) needs an even image size, the camera's is {w}x{h}: "
                                "give a camera of even width and height, or leave --h264-crf out (MJPEG)")
            self._out = av.open(str(path), "w")
            self._stream = self._out.add_stream("libx264", rate=int(round(fps)))
            self._stream.width, self._stream.height, self._stream.pix_fmt = w, h, "yuv420p"
            self._stream.codec_context.color_range = 2      # full range, as a JPEG's YCbCr (AVCOL_RANGE_JPEG)
            self._stream.options = {"crf": str(int(h264_crf)), "preset": H264_PRESET}
        else:
            import cv2

            self._out = cv2.VideoWriter(str(path), cv2.CAP_OPENCV_MJPEG, cv2.VideoWriter_fourcc(*"MJPG"), fps,
                                        (w, h), isColor=True)
            if not self._out.isOpened():
                raise UserError(f"cannot open a video writer for {path}")
            self._out.set(cv2.VIDEOWRITER_PROP_QUALITY, float(jpeg_quality))

    def write(self, bgr: np.ndarray) -> None:
        if self.h264:
            import av

            frame = av.VideoFrame.from_ndarray(jfif_i420(bgr), format="yuv420p")
            for packet in self._stream.encode(frame):
                self._out.mux(packet)
        else:
            self._out.write(bgr)

    def close(self) -> None:
        if self.h264:
            for packet in self._stream.encode():       # the frames the encoder still holds
                self._out.mux(packet)
            self._out.close()
        else:
            self._out.release()
