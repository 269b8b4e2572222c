"""``ram view``: serve the 3D page for a design, a map, a poses file or a live stream until Ctrl-C."""

from __future__ import annotations

import sys
import time
from pathlib import Path

from ramdesign.errors import UserError


def run_view(path: Path, *, design: Path | None = None, poses: Path | None = None, live: str | None = None,
             camera: Path | None = None, port: int = 8080, host: str = "127.0.0.1", no_browser: bool = False,
             loop: bool = False, quiet: bool = False) -> None:
    """See ``ram view --help``."""
    if live is not None and camera is None:
        raise UserError("--live tracks the target: give --camera, the camera file of that camera")
    if camera is not None and live is None:
        raise UserError("--camera is for --live: give --live CAMERA_OR_VIDEO too, or leave --camera out")
    if not 0 <= port <= 65535:
        raise UserError(f"--port must be 0..65535 (0: any free port), got {port}")
    from .scene import load_scene

    scene = load_scene(Path(path), design=design, poses=poses)
    cam = None
    if live is not None:
        from mapper.camera import Camera

        cam = Camera.load(camera)                # a bad camera file is named before the server starts
    from .server import Viewer

    viewer = Viewer(scene, host=host, port=port, camera_world=live is not None)
    try:
        # the URL goes to stdout (a script or test reads it there), everything else to stderr
        print(viewer.url, flush=True)
        if not quiet:
            print(f"ram view: {scene.describe()}; open {viewer.url} (Ctrl-C to stop)", file=sys.stderr, flush=True)
        if not no_browser:
            import webbrowser

            webbrowser.open(viewer.url)
        if live is not None:
            from .live import stream

            stream(viewer, live, Path(path), cam, camera, loop=loop, quiet=quiet)
        while True:
            time.sleep(3600)
    finally:
        viewer.stop()
