"""Params of stage ``export`` (stages/export.py, drops_core.export) and of ``drops export``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated, Literal

from drops_core.bounds import Count, Fps, Fraction, Frames, Pixels, Positive, PositiveCount, Range, Rate, UnitInterval
from drops_core.params.evaluate import Params as EvaluateParams


@dataclass(frozen=True, kw_only=True)
class Params:
    per_frame_ply: bool | Literal["auto"]  # frames/frame_<t>.ply: true | false | auto (up to per_frame_ply_max_mb)
    orbit_frames: Frames | None  # frames (= cameras) of orbit.mp4 (none: max(2 × the model's frames, 60))
    fps: Fps | None  # frame rate of orbit.mp4 and tracks.mp4 (none: the scene's)
    num_tracks: Count  # trajectories drawn in tracks.png / tracks.mp4 (farthest-point sample of the foreground)
    # tracks.png / tracks.mp4 are rendered at this multiple of the camera size (thinner lines)
    track_upscale: Annotated[int, Range(1, 16, integer=True)] = 1
    track_tail: Frames | None = None  # tracks.mp4 draws each trajectory over its last this many frames (none: all)
    num_previews: Count = 6  # without an evaluate artifact: test views rendered for the report
    backend: str = "auto"  # rasteriser: auto | cpp | torch | gsplat
    per_frame_ply_max_mb: Rate = 256.0  # per_frame_ply auto: write the PLY sequence only up to this size, MB
    recording: bool = True  # write viewer.html, the offline 4D recording
    recording_max_mb: Rate = 64.0  # viewer.html shows a subset of the Gaussians above this size, MB
    tapvid3d: bool = True  # write tracks_tapvid3d.npz (the predicted tracks in the TAP-Vid-3D layout)
    # tracks_tapvid3d.npz: Gaussians with foreground probability >= this are matched to the GT tracks (default: the
    # evaluate stage's default, so both match the same Gaussians)
    track_fg_threshold: Fraction = EvaluateParams.track_fg_threshold
    # animated.glb / animated.usdc: the object's mesh moved by the fitted motion (drops_core.mesh; README "Animated
    # mesh")
    gltf: bool = True  # write animated.glb (glTF 2.0, morph targets keyed per frame)
    usd: bool = True  # write animated.usdc (time-sampled mesh points + the Gaussians as UsdGeomPoints)
    animated_max_mb: Positive = 256.0  # skip either file above this estimated size, MB (a log line says so)
    mesh_source: str = "auto"  # auto (the scene's pre-scan mesh if it names one, else extract) | prescan | extract
    mesh_faces: PositiveCount = 20000  # the mesh is decimated to at most this many faces
    mesh_resolution: PositiveCount = 128  # extraction: TSDF voxels along the longest side of the foreground box
    mesh_views: PositiveCount = 32  # extraction: cameras (Fibonacci sphere) whose rendered depth is fused
    mesh_view_size: Pixels = 192  # extraction: their image size, pixels
    # extraction: a rendered depth is fused only where at least this many other views see the same surface (within
    # a voxel); 0: every depth (drops_core.mesh.extract.consistent_depths)
    mesh_consistent_views: Count = 2
    mesh_skinning: str = "lbs"  # lbs (blend of the nearest Gaussians' motions) | bones (coarse Gaussians as bones)
    skin_neighbours: PositiveCount = 8  # drivers blended per vertex
    bone_fraction: UnitInterval = 0.01  # mesh_skinning bones: this fraction of the foreground Gaussians are bones
    min_bones: PositiveCount = 64  # mesh_skinning bones: at least this many
    world_up: str = "auto"  # the world axis that becomes the files' +Y: +x .. -z, or auto (nearest the cameras' up)
