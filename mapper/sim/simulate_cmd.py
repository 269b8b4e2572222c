"""``ram simulate``: write a video of the (as-built) target (MJPEG, or H.264: ``encoders``), its camera file and
the exact truth."""

from __future__ import annotations

import json
import os
import sys
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Iterator

import numpy as np

from ramdesign.atomic import check_output_dir, final_path, staged_dir
from ramdesign.provenance import provenance

from mapper.camera import Camera, thesis_webcam
from mapper.sim.encoders import video_name
from mapper.sim.simulate import SimConfig, Simulator
from mapper.sim.target import TargetModel


def rendered_in_order(sim: Simulator, workers: int | None = None) -> Iterator[tuple[np.ndarray, dict]]:
    """``sim.camera_image(k)`` for k = 0, 1, ..., rendered ahead on ``workers`` threads (default: one a core,
    at most 4): the renderer's work is numpy's and OpenCV's on large arrays, which run outside the GIL. Each
    frame draws from its own generator, so the frames are the same whatever the threads. Stopping early (an
    interrupt) drops the frames not yet started; those being rendered finish first."""
    workers = max(1, workers or min(os.cpu_count() or 1, 4))
    pool = ThreadPoolExecutor(max_workers=workers, thread_name_prefix="render")
    pending: deque = deque()
    try:
        for k in range(len(sim)):
            pending.append(pool.submit(sim.camera_image, k))
            if len(pending) > workers:
                yield pending.popleft().result()
        while pending:
            yield pending.popleft().result()
    finally:
        pool.shutdown(wait=False, cancel_futures=True)


def write_video(path: Path, sim: Simulator, *, quiet: bool = False) -> list[dict]:
    """Render every frame into a video at ``path`` (the camera's encoder: MJPEG, or H.264 with
    ``processing.h264_crf``); return the per-frame truth."""
    import cv2
    from ramdesign.progress import bar

    from mapper.sim.encoders import VideoEncoder

    cam = sim.camera
    writer = VideoEncoder(path, (cam.width, cam.height), sim.cfg.fps, jpeg_quality=sim.processing.jpeg_quality,
                          h264_crf=sim.processing.h264_crf)
    frames = []
    progress = bar(total=len(sim), desc="rendering", enabled=not quiet)
    try:
        for img, truth in rendered_in_order(sim):
            writer.write(img if img.ndim == 3 else cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))   # both want 3 channels
            frames.append(truth)
            progress.update(1)
    finally:
        progress.close()
        writer.close()
    return frames


def contact_sheet(video: Path, n: int = 6, width_px: int = 1280) -> np.ndarray:
    """A grid of n frames spread over the video (what the user would look at first)."""
    import cv2

    cap = cv2.VideoCapture(str(video))
    total = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
    picks = np.linspace(0, max(total - 1, 0), n).astype(int)
    tiles = []
    for k in picks:
        cap.set(cv2.CAP_PROP_POS_FRAMES, int(k))
        ok, fr = cap.read()
        if ok:
            fr = cv2.resize(fr, (width_px // 3, int(fr.shape[0] * (width_px // 3) / fr.shape[1])),
                            interpolation=cv2.INTER_AREA)
            cv2.putText(fr, f"frame {k}", (8, 22), cv2.FONT_HERSHEY_SIMPLEX, 0.6, (0, 255, 255), 1, cv2.LINE_AA)
            tiles.append(fr)
    cap.release()
    while len(tiles) % 3:
        tiles.append(np.zeros_like(tiles[0]))
    return np.vstack([np.hstack(tiles[i:i + 3]) for i in range(0, len(tiles), 3)])


def as_built(model: TargetModel, cfg: SimConfig) -> TargetModel:
    """The target as ``cfg`` has it built: stickers offset and turned from ``model``'s by its seed."""
    target_seed = cfg.seed if cfg.target_seed is None else cfg.target_seed
    rng = np.random.default_rng(np.random.SeedSequence(target_seed).spawn(4)[3])
    return model.as_built(rng, offset_rms_mm=cfg.as_built_mm, turn_rms_deg=cfg.as_built_deg, scale=cfg.print_scale)


def run_simulate(design: Path, camera_path: Path | None, cfg: SimConfig, out: Path, *, force: bool = False,
                 quiet: bool = False) -> dict:
    """Validate everything, then render into a staging folder that replaces ``out`` when complete."""
    import cv2

    cfg.validate()
    model = TargetModel.from_design(Path(design))
    camera = Camera.load(camera_path) if camera_path is not None else thesis_webcam()
    check_output_dir(Path(out), force=force)
    built = as_built(model, cfg)
    sim = Simulator(built, camera, cfg)       # raises UserError for a camera inside the body
    video = video_name(sim.processing.h264_crf)
    with staged_dir(Path(out)) as tmp:
        frames = write_video(tmp / video, sim, quiet=quiet)
        camera.save(tmp / "camera.yml")
        built.true_map().save(tmp / "truth_map.yml")
        truth = {"provenance": provenance(), "units": "m",
                 "markers": {str(s.marker_id): s.corners_m().tolist() for s in built.stickers},
                 "simulation": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
                 "camera_processing": sim.processing.describe(),
                 "frames": frames}
        (tmp / "truth.json").write_text(json.dumps(truth) + "\n")
        cv2.imwrite(str(tmp / "preview.png"), contact_sheet(tmp / video))
    if not quiet:
        seen = np.mean([len(f["corners_px"]) for f in frames])
        print(f"wrote {final_path(out)}/: {video} ({len(frames)} frames, {seen:.1f} markers visible per frame, camera "
              f"{sim.processing.describe()}), camera.yml, truth.json, truth_map.yml, preview.png", file=sys.stderr)
    return truth
