"""What the viewer shows, read from a published results folder (``outputs/<scene>/``) and nothing else.

Required: ``canonical.ply`` (the exported canonical Gaussians) and ``trajectories.parquet`` (their per-frame world
positions and orientations). Optional, written by ``export``: ``cameras.parquet`` (scene-format camera rows without
image paths: video, test and pre-scan cameras), ``scene_info.json`` (fps, frame count, background) and
``gt_tracks.parquet`` (the scene's ground-truth 3D tracks). So a results folder copied to another machine opens as
it is.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from drops_core import bounds
from drops_core.cameras import Camera
from drops_core.errors import InputError, MissingArtifactError

if TYPE_CHECKING:
    from drops_core.dynamic import DynamicModel

CAMERAS_FILE = "cameras.parquet"
INFO_FILE = "scene_info.json"
GT_TRACKS_FILE = "gt_tracks.parquet"
DEFAULT_FPS = 30.0


@dataclass(frozen=True)
class CameraRow:
    """One camera of the published ``cameras.parquet``."""

    split: str  # "video" | "test" | "prescan"
    frame: int
    view: int
    camera: Camera


@dataclass
class ViewerData:
    """A fitted result as numpy arrays. T frames, N Gaussians, K GT tracks."""

    root: Path
    name: str
    fps: float
    background: tuple[float, float, float] | None
    model: DynamicModel  # on the CPU; canonical from canonical.ply (fg = 1: the PLY has no foreground)
    cameras: list[CameraRow]
    gt_tracks: np.ndarray | None  # [T, K, 3] world metres, NaN where a track misses a frame
    notes: list[str]  # what is missing from the folder (shown by `drops view`)

    @property
    def num_frames(self) -> int:
        return self.model.num_frames

    @property
    def num_gaussians(self) -> int:
        return len(self.model.canonical)

    def split(self, name: str) -> list[CameraRow]:
        return [c for c in self.cameras if c.split == name]


def resolve_results(seq: str) -> Path:
    """SEQ → its results folder: a folder holding ``trajectories.parquet`` or ``canonical.ply`` as it is; a scene
    folder (``scene.json``) → ``outputs/<its name>``; otherwise a scene name → ``outputs/<seq>``."""
    from drops_core.pipeline.runner import outputs_root

    p = Path(seq)
    if p.is_dir() and ((p / "trajectories.parquet").is_file() or (p / "canonical.ply").is_file()):
        return p
    if p.is_dir() and (p / "scene.json").is_file():
        try:
            return outputs_root() / json.loads((p / "scene.json").read_text())["name"]
        except (ValueError, KeyError) as e:
            raise InputError(f"{p / 'scene.json'} has no readable 'name' ({e})") from e
    return outputs_root() / p.name if p.is_dir() else outputs_root() / seq


def load_results(folder, seq: str | None = None) -> ViewerData:
    """Read a results folder; a missing fitted model raises MissingArtifactError naming the command to run."""
    from drops_core.dynamic import DynamicModel
    from drops_core.formats.trajectories import read_trajectories
    from drops_core.prescan.from_ply import load_3dgs_ply

    root = Path(folder)
    seq = seq or root.name
    missing = [f for f in ("canonical.ply", "trajectories.parquet") if not (root / f).is_file()]
    if missing:
        raise MissingArtifactError(
            f"no fitted model in {root}/ ({' and '.join(missing)} missing): run "
            f"`drops run {seq}` first (or `drops export {seq}` if the fit is cached)"
        )
    try:
        canonical, _ = load_3dgs_ply(root / "canonical.ply")
        means, quats = read_trajectories(root / "trajectories.parquet")
    except InputError as e:
        raise InputError(f"{e}; re-export the results folder: `drops export {seq}`") from None
    if means.shape[1] != len(canonical):
        raise InputError(
            f"{root / 'canonical.ply'} has {len(canonical)} Gaussians but {root / 'trajectories.parquet'}"
            f" has {means.shape[1]}: they come from different runs; re-run `drops export {seq}`"
        )
    info, notes = _read_info(root)
    cameras = _read_cameras(root, notes)
    gt = _read_gt_tracks(root / GT_TRACKS_FILE, int(means.shape[0]))
    bg = info.get("background")
    return ViewerData(
        root=root,
        name=str(info.get("scene", root.name)),
        fps=float(bounds.to_number(info.get("fps", DEFAULT_FPS), bounds.FPS, f"{root / INFO_FILE}: 'fps'")),
        background=None if bg is None else tuple(float(c) for c in bg),
        model=DynamicModel(canonical, means, quats),
        cameras=cameras,
        gt_tracks=gt,
        notes=notes,
    )


def _read_info(root: Path) -> tuple[dict, list[str]]:
    p = root / INFO_FILE
    if not p.is_file():
        return {}, [f"{INFO_FILE} missing (an older export): playing at {DEFAULT_FPS:g} fps"]
    try:
        info = json.loads(p.read_text())
    except ValueError as e:
        raise InputError(f"{p} is not valid JSON ({e}); re-run `drops export`") from e
    bg = info.get("background") if isinstance(info, dict) else None
    if not isinstance(info, dict) or not (bg is None or _is_colour(bg)):
        raise InputError(
            f"{p}: expected an object with fps and background null or [r, g, b] in 0..1; re-run `drops export`"
        )
    return info, []


def _is_colour(value) -> bool:
    """[r, g, b] with each a number in 0..1."""
    return isinstance(value, list) and len(value) == 3 and all(bounds.FRACTION.problem(c) is None for c in value)


def _read_cameras(root: Path, notes: list[str]) -> list[CameraRow]:
    from drops_core.io import read_table

    p = root / CAMERAS_FILE
    if not p.is_file():
        notes.append(f"{CAMERAS_FILE} missing (an older export): no camera frustums")
        return []
    t = read_table(p).to_pydict()
    missing = [c for c in ("split", "frame", "view", "width", "height", "fx", "fy", "cx", "cy", "w2c") if c not in t]
    if missing:
        raise InputError(f"{p}: missing column(s) {', '.join(missing)}; re-run `drops export`")
    rows = []
    for i in range(len(t["frame"])):
        _check_camera_row(p, i, t)
        w2c = np.asarray(t["w2c"][i], np.float64).reshape(4, 4)
        cam = Camera(
            float(t["fx"][i]),
            float(t["fy"][i]),
            float(t["cx"][i]),
            float(t["cy"][i]),
            w2c,
            int(t["width"][i]),
            int(t["height"][i]),
        )
        rows.append(CameraRow(str(t["split"][i]), int(t["frame"][i]), int(t["view"][i]), cam))
    return rows


def _check_camera_row(path: Path, i: int, t: dict) -> None:
    """Row ``i`` of the published cameras table within :mod:`drops_core.bounds` (image size, focal length,
    principal point, a finite 16-value w2c with its translation in range), else InputError naming it."""
    w, h = t["width"][i], t["height"][i]
    problems = [f"{k} {p}" for k, v in (("width", w), ("height", h)) if (p := bounds.IMAGE_SIDE.problem(v))]
    if not problems:
        problems += [f"{k} {p}" for k in ("fx", "fy") if (p := bounds.focal_problem(t[k][i], w, h))]
        problems += [
            f"{k} {p}"
            for k, size in (("cx", w), ("cy", h))
            if (p := bounds.principal_point_problem(t[k][i], size, max(w, h)))
        ]
    m = t["w2c"][i]
    if not (isinstance(m, list) and len(m) == 16 and all(bounds.COORDINATE.problem(v) is None for v in m)):
        problems.append("w2c must be 16 finite numbers within ±1e6")
    if problems:
        raise InputError(f"{path} row {i}: {problems[0]}; re-run `drops export`")


def _read_gt_tracks(path: Path, num_frames: int) -> np.ndarray | None:
    """gt_tracks.parquet (long format) → [T, K, 3], NaN where a track misses a frame; None if absent."""
    from drops_core.scene.format import read_gt_tracks

    if not path.is_file():
        return None
    return read_gt_tracks(path, num_frames)[0]
