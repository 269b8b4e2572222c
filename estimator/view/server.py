"""The 3D page of ``ram view``, drawn with viser (PyPI; its client is one self-contained HTML file, so the page
works without internet, and the browser talks to this process over a websocket).

Two worlds: the map's (RAM) frame, z up, for a design or a map on its own; or the camera's frame (OpenCV's,
y down) when there are stations or a live stream, with the target drawn at its pose. A map's markers carry
their deviation from the design as a coloured outline, a fill and an arrow, exaggerated by a slider (the
deviations are tenths of a millimetre on a 100 mm body), and their 2-sigma ellipsoid at the same scale.
viser has no hover events: clicking a marker shows its figures in the panel, and the panel lists them all.
"""

from __future__ import annotations

import contextlib
import io
import threading

import numpy as np

from ramdesign.transforms import quat_from_R

from .scene import MarkerView, ViewScene

LIFT_M = 0.0006              # overlays sit this far out of the face, above the texture (no z-fighting)
ARROW_TARGET_M = 0.03        # at the slider's top the largest deviation arrow is this long
FRUSTUMS_MAX = 60            # mapping frames drawn as frustums (every n-th of a long video)


def _colours(values: np.ndarray, vmax: float) -> np.ndarray:
    """(n,3) uint8 viridis colours of ``values`` on 0..vmax."""
    from matplotlib import colormaps

    return (np.asarray(colormaps["viridis"](np.clip(values / max(vmax, 1e-12), 0, 1)))[:, :3] * 255).astype(np.uint8)


def legend_html(vmax_mm: float) -> str:
    """A colour bar for the deviation colours, 0..vmax mm."""
    from matplotlib import colormaps

    stops = ", ".join(f"rgb({int(r * 255)},{int(g * 255)},{int(b * 255)}) {p * 100:.0f}%"
                      for p in np.linspace(0, 1, 6) for r, g, b, _ in [colormaps["viridis"](p)])
    return (f'<div style="font-size:0.8em">deviation from the design (centre offset)'
            f'<div style="height:12px;border-radius:3px;background:linear-gradient(to right, {stops})"></div>'
            f'<div style="display:flex;justify-content:space-between"><span>0 mm</span>'
            f'<span>{vmax_mm / 2:.3f}</span><span>{vmax_mm:.3f} mm</span></div></div>')


def marker_text(m: MarkerView) -> str:
    lines = [f"**marker {m.id}**"]
    if m.deviation_mm is not None:
        d = m.offset_m * 1000
        lines.append(f"deviation {m.deviation_mm:.3f} mm (x {d[0]:+.3f}, y {d[1]:+.3f}, z {d[2]:+.3f})")
    if m.sigma_mm is not None:
        lines.append(f"2-sigma {2 * m.sigma_mm:.4f} mm per axis")
    if m.rms_px is not None:
        lines.append(f"residual {m.rms_px:.3f} px RMS (weighted) over {m.observations} observations")
    return "  \n".join(lines)


def _ellipsoid(cov_m2: np.ndarray, scale: float):
    """Vertices and faces of the 2-sigma ellipsoid of a (3,3) covariance, ``scale`` times enlarged."""
    import trimesh

    sphere = trimesh.creation.icosphere(subdivisions=2)
    w, V = np.linalg.eigh(cov_m2)
    A = V * (2.0 * np.sqrt(np.maximum(w, 0)) * scale)
    return sphere.vertices @ A.T, sphere.faces


class Viewer:
    """A viser server showing one ViewScene; ``live_update`` moves the target for a stream."""

    def __init__(self, scene: ViewScene, *, host: str = "127.0.0.1", port: int = 8080, camera_world: bool = False):
        import viser

        self.scene = scene
        with contextlib.redirect_stdout(io.StringIO()):      # viser prints a banner: stdout carries the URL
            self.server = viser.ViserServer(host=host, port=port, label="ram view", verbose=False)
        self.server.gui.configure_theme(control_width="large", dark_mode=False, show_share_button=False)
        self.camera_world = camera_world or bool(scene.stations)
        self.root = "/target" if self.camera_world else "/ram"
        self.lock = threading.Lock()
        self._overlay_handles: list = []
        self._build()

    @property
    def url(self) -> str:
        return f"http://{self.server.get_host()}:{self.server.get_port()}"

    # ---------------------------------------------------------------------------------------------------
    def _build(self) -> None:
        s, sc, gui = self.scene, self.server.scene, self.server.gui
        world = "the camera's (x right, y down, z forward; the target at its pose)" if self.camera_world else s.frame
        gui.add_markdown(f"### ram view\n{s.title}  \n**{s.describe()}**  \nframe: {world}")
        self.status = gui.add_markdown("")
        if self.camera_world:
            sc.set_up_direction("-y")
            sc.add_camera_frustum("/camera", fov=np.radians(50), aspect=4 / 3, scale=0.08, thickness=0.002,
                                  color=(40, 40, 40))
            sc.add_label("/camera/label", "camera", position=(0, -0.02, 0))
            self._root_handle = sc.add_frame(self.root, axes_length=0.03, axes_radius=0.0008)
        else:
            sc.set_up_direction("+z")
            sc.add_frame(self.root, show_axes=False)
            c = np.mean([m.centre_m for m in s.markers], axis=0)
            span = self._grid_span = float(np.ceil(max(0.3, 2.6 * self._size_m()) * 10) / 10)   # decimetres
            z0 = min(0.0, float(np.min([m.corners_m[:, 2].min() for m in s.markers])) - 0.002)  # under them all
            sc.add_grid("/grid", width=span, height=span, cell_size=0.01, section_size=0.05, plane="xy",
                        position=(c[0], c[1], z0))
            self._axes(self.root)
        self._initial_view()
        if s.mesh_glb is not None:
            sc.add_glb(f"{self.root}/body", s.mesh_glb.read_bytes())
        self.info = gui.add_markdown("click a marker for its figures" if s.kind == "map" else "")
        if s.has_deviations:
            d = s.deviations_mm()
            self.vmax_mm = float(d.max())
            # true scale first (the colours carry the deviation); the slider's top makes the largest arrow long
            top = float(np.clip(ARROW_TARGET_M / max(self.vmax_mm / 1000, 1e-9), 10, 5000))
            self.exaggeration = gui.add_slider("exaggeration (x)", min=1, max=round(top), step=1, initial_value=1)
            self.exaggeration.on_update(lambda _: self._draw_overlays())
            gui.add_html(legend_html(self.vmax_mm))
        else:
            self.exaggeration = None
            self.vmax_mm = 0.0
        self._draw_overlays()
        if s.camera_poses and not self.camera_world:       # the mapping video's cameras are in the map's frame
            self._frustums()
        if s.stations:
            self._stations()
        if s.kind == "map":
            with gui.add_folder("all markers", expand_by_default=False):
                gui.add_markdown(self._table())

    def _initial_view(self) -> None:
        """Look at the target from 35 cm, up and to the side (viser's default stands 5 m off)."""
        cam = self.server.initial_camera
        cam.near, cam.fov = 0.002, np.radians(50)
        if self.camera_world:
            st = self.scene.stations
            at = np.mean([x.T_cam_map[:3, 3] for x in st], axis=0) if st else np.array([0, 0, 1.0])
            cam.look_at, cam.position, cam.up = at, (0.25, -0.35, -0.45), (0, -1, 0)   # behind the camera
        else:
            c = np.mean([m.centre_m for m in self.scene.markers], axis=0)
            cam.look_at, cam.position, cam.up = c, c + 3.0 * self._size_m() * np.array([0.75, -0.6, 0.5]), (0, 0, 1)

    def _size_m(self) -> float:
        """Radius of the markers about their centre: the target's size."""
        c = np.vstack([m.corners_m for m in self.scene.markers])
        return float(np.max(np.linalg.norm(c - c.mean(axis=0), axis=1)))

    def _axes(self, root: str) -> None:
        """RAM axes reaching out of the body, labelled with their length in mm, and a 10 mm grid."""
        sc = self.server.scene
        L = float(np.ceil(1.4 * self._size_m() * 100) / 100)            # m, whole centimetres
        sc.add_frame(f"{root}/axes", axes_length=L, axes_radius=0.0008)
        for i, name in enumerate("xyz"):
            p = np.zeros(3)
            p[i] = L * 1.08
            sc.add_label(f"{root}/axes/{name}", f"{name} {L * 1000:.0f} mm", position=p)
        h = self._grid_span / 2
        sc.add_label("/grid/label", "grid 10 mm", position=(0.9 * h, -0.9 * h, 0))      # near the grid's corner

    def _draw_overlays(self) -> None:
        """Marker outlines, fills, ids, deviation arrows and 2-sigma ellipsoids at the slider's exaggeration."""
        with self.lock:
            for h in self._overlay_handles:
                h.remove()
            self._overlay_handles = []
            sc, s = self.server.scene, self.scene
            k = float(self.exaggeration.value) if self.exaggeration is not None else 1.0
            devs = np.array([m.deviation_mm if m.deviation_mm is not None else 0.0 for m in s.markers])
            cols = _colours(devs, self.vmax_mm) if s.has_deviations else np.tile([30, 120, 230], (len(s.markers), 1))
            arrows, arrow_cols = [], []
            for m, col in zip(s.markers, cols):
                base = m.design_m if m.design_m is not None else m.corners_m
                shown = base + k * (m.corners_m - base) + m.normal * LIFT_M
                name = f"{self.root}/markers/{m.id}"
                seg = np.stack([shown, np.roll(shown, -1, axis=0)], axis=1)
                self._overlay_handles.append(sc.add_line_segments(f"{name}/outline", seg, tuple(int(c) for c in col),
                                                                  thickness=0.0008))
                fill = sc.add_mesh_simple(f"{name}/fill", shown.astype(np.float32), np.array([[0, 1, 2], [0, 2, 3]]),
                                          color=tuple(int(c) for c in col), opacity=0.35, side="double")
                fill.on_click(lambda _e, m=m: self._show(m))
                self._overlay_handles.append(fill)
                self._overlay_handles.append(sc.add_label(f"{name}/id", str(m.id),
                                                          position=shown.mean(axis=0) + m.normal * 0.004,
                                                          depth_test=True))
                if m.design_m is not None:
                    c0 = base.mean(axis=0) + m.normal * LIFT_M * 2
                    arrows.append([c0, c0 + k * m.offset_m])
                    arrow_cols.append(col)
                cov = m.centre_cov_mm2()
                if cov is not None and m.design_m is not None:
                    v, f = _ellipsoid(cov * 1e-6, k)
                    self._overlay_handles.append(sc.add_mesh_simple(
                        f"{name}/sigma2", (v + shown.mean(axis=0)).astype(np.float32), f, color=(230, 60, 60),
                        opacity=0.5))
            if arrows:
                self._overlay_handles.append(sc.add_arrows(f"{self.root}/deviation", np.array(arrows, np.float32),
                                                           np.array(arrow_cols, np.uint8), shaft_radius=0.0004,
                                                           head_radius=0.0012, head_length=0.002))

    def _show(self, m: MarkerView) -> None:
        self.info.content = marker_text(m)

    def _table(self) -> str:
        rows = ["| id | deviation mm | 2-sigma mm | residual px | seen |", "|---|---|---|---|---|"]
        order = sorted(self.scene.markers, key=lambda m: -(m.deviation_mm or 0.0))
        for m in order:
            f = lambda v, fmt: "" if v is None else format(v, fmt)      # noqa: E731
            two_sigma = None if m.sigma_mm is None else 2 * m.sigma_mm
            rows.append(f"| {m.id} | {f(m.deviation_mm, '.3f')} | {f(two_sigma, '.4f')} | {f(m.rms_px, '.3f')} "
                        f"| {f(m.observations, 'd')} |")
        return "\n".join(rows)

    def _frustums(self) -> None:
        s, sc = self.scene, self.server.scene
        w, h = s.image_size if s.image_size else (4, 3)
        fov = 2 * np.arctan(h / (2 * s.K[1, 1])) if s.K is not None else np.radians(50)
        stride = max(1, int(np.ceil(len(s.camera_poses) / FRUSTUMS_MAX)))
        shown = self.server.gui.add_checkbox("mapping cameras", initial_value=True)
        handles = []
        for j, T in enumerate(s.camera_poses[::stride]):
            handles.append(sc.add_camera_frustum(f"{self.root}/cameras/{j}", fov=float(fov), aspect=w / h, scale=0.02,
                                                 thickness=0.0005, color=(120, 120, 120), wxyz=quat_from_R(T[:3, :3]),
                                                 position=T[:3, 3]))

        def toggle(_):
            for hd in handles:
                hd.visible = shown.value

        shown.on_update(toggle)
        self.server.gui.add_markdown(f"{len(s.camera_poses)} mapping frames ({len(handles)} drawn)")

    def _stations(self) -> None:
        s, sc, gui = self.scene, self.server.scene, self.server.gui
        lines = ["| station | frames | RP mm | RP rot deg |", "|---|---|---|---|"]
        for j, st in enumerate(s.stations):
            T = st.T_cam_map
            sc.add_frame(f"/stations/S{j + 1}", axes_length=0.02, axes_radius=0.0006, wxyz=quat_from_R(T[:3, :3]),
                         position=T[:3, 3])
            sc.add_label(f"/stations/S{j + 1}/label", f"S{j + 1} RP {st.rp_mm:.3f} mm", position=(0, 0, -0.06))
            lines.append(f"| S{j + 1} | {len(st.frames)} | {st.rp_mm:.4f} | {st.rp_rot_deg:.4f} |")
        gui.add_markdown(f"{len(s.stations)} stations (ISO 9283 RP)\n\n" + "\n".join(lines))
        pick = gui.add_dropdown("target at station", [f"S{j + 1}" for j in range(len(s.stations))])
        pick.on_update(lambda _: self.place(s.stations[int(pick.value[1:]) - 1].T_cam_map))
        self.place(s.stations[0].T_cam_map)

    # ---------------------------------------------------------------------------------------------------
    def place(self, T_cam_map: np.ndarray) -> None:
        """Put the target at a pose in the camera frame."""
        self._root_handle.wxyz, self._root_handle.position = quat_from_R(T_cam_map[:3, :3]), T_cam_map[:3, 3]

    def live_update(self, k: int, pose, n_markers: int, fps: float) -> None:
        if pose is None:
            self.status.content = f"frame {k}: target not found"
            return
        T = pose.T_cam_map
        self.place(T)
        t = T[:3, 3] * 1000
        self.status.content = (f"**live** frame {k} ({fps:.0f} fps): t = ({t[0]:.2f}, {t[1]:.2f}, {t[2]:.2f}) mm, "
                               f"1-sigma {pose.sigma_pos_mm:.3f} mm / {pose.sigma_rot_deg:.4f} deg, "
                               f"{n_markers} markers")

    def stop(self) -> None:
        with contextlib.redirect_stdout(io.StringIO()):
            self.server.stop()
