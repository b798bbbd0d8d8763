"""The 4D scene on a viser ``SceneApi``: deformed Gaussians, canonical model, fitted and GT track polylines, the
video camera's frustum at the current frame, test and pre-scan cameras. Shared by ``drops view`` (live, with a GUI)
and the offline recording written by ``export``. Node names are stable: see ``NODES``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drops_core.viewer import geometry as geo

NODES = {
    "deformed": "/gaussians/deformed",
    "canonical": "/gaussians/canonical",
    "tracks": "/tracks/fitted",
    "gt_tracks": "/tracks/gt",
    "video": "/cameras/video",
    "video_path": "/cameras/video_path",
    "test": "/cameras/test",
    "prescan": "/cameras/prescan",
}
START_FOV_DEG = 45.0  # vertical field of view of the start view
COLOURS = {"video": (230, 120, 20), "test": (40, 110, 220), "prescan": (150, 150, 150), "gt": (20, 20, 20)}


@dataclass
class SceneOptions:
    num_tracks: int = 200  # fitted tracks shown (a farthest-point subset of the Gaussians)
    tail: int = 10  # frames of track history drawn behind the current frame
    num_gt_tracks: int = 200
    show_canonical: bool = False
    show_prescan: bool = False  # many cameras around the object: off at first


class FourDScene:
    """Builds every node once, then ``set_frame`` / ``set_tail`` / ``set_num_tracks`` / ``set_visible`` update
    them in place. The deformed Gaussians are one node whose buffer is replaced per frame (one node per frame,
    shown one at a time, was slower: viser's browser client draws and sorts hidden splats too)."""

    def __init__(self, scene_api, data, options: SceneOptions | None = None):
        self.api, self.data = scene_api, data
        self.opt = options or SceneOptions()
        self.frame = 0
        self.centre, self.radius = geo.scene_extent(data.model)
        self.line_width = 0.004 * self.radius
        self.frustum_scale = 0.12 * self.radius
        self.nodes: dict = {}
        self.shown: dict = {}  # key -> the user's show / hide choice
        self._paths, self._colours = geo.track_paths(data.model, self.opt.num_tracks)
        self._gt = None if data.gt_tracks is None else geo.gt_track_subset(data.gt_tracks, self.opt.num_gt_tracks)
        self._add_gaussians()
        self._add_cameras()
        self._update_lines()

    # -- building -----------------------------------------------------------------------------------------------
    def _add_gaussians(self):
        m = self.data.model
        self.nodes["deformed"] = self.api.add_gaussian_splats(NODES["deformed"], **geo.splats(m, 0))
        self.nodes["canonical"] = self.api.add_gaussian_splats(
            NODES["canonical"], **geo.splats(m, None), visible=self.opt.show_canonical
        )

    def _frustum(self, name, row, colour, visible=True):
        f = geo.frustum(row.camera)
        return self.api.add_camera_frustum(
            name,
            f["fov"],
            f["aspect"],
            scale=self.frustum_scale,
            thickness=self.line_width,
            color=colour,
            wxyz=f["wxyz"],
            position=f["position"],
            visible=visible,
        )

    def _add_cameras(self):
        rows = self.data.cameras
        video = geo.cameras_at(rows, "video", 0)
        if video:
            self.nodes["video"] = self._frustum(NODES["video"], video[0], COLOURS["video"])
            centres = np.array([r.camera.center for r in rows if r.split == "video" and r.view == video[0].view])
            if len(centres) > 1:
                seg = np.stack([centres[:-1], centres[1:]], 1).astype(np.float32)
                self.nodes["video_path"] = self.api.add_line_segments(
                    NODES["video_path"], seg, COLOURS["video"], thickness=0.5 * self.line_width
                )
        self.nodes["test"] = [
            self._frustum(f"{NODES['test']}/{r.view:03d}", r, COLOURS["test"]) for r in geo.cameras_at(rows, "test", 0)
        ]
        self.nodes["prescan"] = [
            self._frustum(f"{NODES['prescan']}/{r.view:03d}", r, COLOURS["prescan"], self.opt.show_prescan)
            for r in geo.cameras_at(rows, "prescan", 0)
        ]

    def _set_lines(self, key, paths, colours):
        seg, col = geo.tail_segments(paths, colours, self.frame, self.opt.tail)
        node = self.nodes.get(key)
        empty = len(seg) == 0  # frame 0 or tail 0: nothing to draw; hidden, with one stand-in segment
        if empty:
            seg = np.stack([self.centre, self.centre + 1e-3 * self.radius])[None].astype(np.float32)
            col = np.zeros((1, 2, 3), np.uint8)
        if node is None:
            node = self.nodes[key] = self.api.add_line_segments(NODES[key], seg, col, thickness=self.line_width)
        else:
            node.points, node.colors = seg, col
        node.visible = self.shown.get(key, True) and not empty

    def _update_lines(self):
        self._set_lines("tracks", self._paths, self._colours)
        if self._gt is not None:
            self._set_lines("gt_tracks", self._gt, np.tile(np.uint8(COLOURS["gt"]), (self._gt.shape[1], 1)))

    # -- updates ------------------------------------------------------------------------------------------------
    def set_frame(self, frame: int):
        """Pose everything at ``frame`` (clipped to 0 .. T - 1)."""
        self.frame = int(np.clip(frame, 0, self.data.num_frames - 1))
        s = geo.splats(self.data.model, self.frame)
        self.nodes["deformed"].set_gaussians(s["centers"], s["covariances"], s["rgbs"], s["opacities"])
        self._update_lines()
        video = geo.cameras_at(self.data.cameras, "video", self.frame)
        if video and "video" in self.nodes:
            f = geo.frustum(video[0].camera)
            self.nodes["video"].wxyz, self.nodes["video"].position = f["wxyz"], f["position"]

    def set_tail(self, tail: int):
        self.opt.tail = max(0, int(tail))
        self._update_lines()

    def set_num_tracks(self, num: int):
        self.opt.num_tracks = max(1, int(num))
        self._paths, self._colours = geo.track_paths(self.data.model, self.opt.num_tracks)
        self._update_lines()

    def set_visible(self, key: str, visible: bool):
        """Show / hide a node group of ``NODES`` (a list of frustums for "test" and "prescan")."""
        self.shown[key] = bool(visible)
        if key in ("tracks", "gt_tracks"):
            self._update_lines()
            return
        node = self.nodes.get(key)
        for n in node if isinstance(node, list) else ([node] if node is not None else []):
            n.visible = bool(visible)
        if key == "video" and "video_path" in self.nodes:
            self.nodes["video_path"].visible = bool(visible)

    def start_view(self) -> tuple[np.ndarray, np.ndarray]:
        """(camera position, look-at) of the start view: :func:`drops_core.viewer.geometry.start_view`."""
        return geo.start_view(self.data.cameras, self.centre, self.radius, START_FOV_DEG)
