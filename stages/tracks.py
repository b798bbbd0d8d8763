"""Stage ``tracks``: K foreground query points on frame 0 tracked through every video frame.

Providers: ``opencv`` (chained DIS flow; with the depth artifact's metric depth (``use_depth``, skipped when the
depth provider is ``none``) each point carries a 3D position that moves with the local rigid motion of the flow
inside its surface (away from silhouettes and depth edges), occluded points with that of their tracked
neighbours, and its visibility is that position's depth test — see
:func:`~drops_core.preprocess.tracks.track_points_depth`; otherwise forward–backward occlusion marking and 2D
re-finding by long-range flow; CPU), ``cotracker`` /
``alltracker`` (learned trackers from ``checkpoint``), ``oracle`` (GT tracks visible at frame 0 projected into the
video cameras — ablations only, recorded ``oracle=True``). Queries: ``num_queries`` pixels spread over frame 0's mask
(from the masks artifact) by farthest-point sampling. ``depth_tracker``: options of the depth-aware tracker
(fields of :class:`~drops_core.preprocess.tracks.TrackerOptions`: ``window``, ``depth_tol``, ``position_sigma``,
``agree_fp``, ``long_neighbours``, ``reacquire_trust``).
Artifact: tracks.parquet (query, frame, x, y, visible, confidence) and queries.parquet (query, x, y) — pixels,
OpenCV pixel centres.
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from drops_core.errors import InputError
from drops_core.io import write_table
from drops_core.upstream import read_depth, read_masks

TRACK_SCHEMA = pa.schema([("query", pa.int32()), ("frame", pa.int32()), ("x", pa.float32()), ("y", pa.float32()),
                          ("visible", pa.bool_()), ("confidence", pa.float32())])
QUERY_SCHEMA = pa.schema([("query", pa.int32()), ("x", pa.float32()), ("y", pa.float32())])


def write_tracks(out, xy, visible, confidence, queries):
    """xy [T, K, 2], visible [T, K], confidence [T, K], queries [K, 2] → tracks.parquet + queries.parquet."""
    T, K = visible.shape
    q = np.tile(np.arange(K, dtype=np.int32), T)
    f = np.repeat(np.arange(T, dtype=np.int32), K)
    write_table(out / "tracks.parquet", {"query": q, "frame": f, "x": xy[..., 0].reshape(-1).astype(np.float32),
                                         "y": xy[..., 1].reshape(-1).astype(np.float32),
                                         "visible": visible.reshape(-1).astype(bool),
                                         "confidence": confidence.reshape(-1).astype(np.float32)}, TRACK_SCHEMA)
    write_table(out / "queries.parquet", {"query": np.arange(K, dtype=np.int32),
                                          "x": queries[:, 0].astype(np.float32),
                                          "y": queries[:, 1].astype(np.float32)}, QUERY_SCHEMA)


def oracle_tracks(scene):
    """GT tracks visible at frame 0, projected: (xy [T, K, 2], visible [T, K], queries [K, 2])."""
    from drops_core.preprocess.metrics import project_gt_tracks

    gt = scene.load_gt_tracks()
    if gt is None:
        raise InputError(f"tracks provider 'oracle' needs {scene.root}/gt_tracks.parquet, which is absent")
    xyz, vis, _ = gt
    cams = [scene.video_frame(t).camera for t in range(scene.num_frames)]
    uv = project_gt_tracks(xyz, cams)
    if vis is None:
        vis = np.isfinite(uv).all(-1)
    sel = vis[0] & np.isfinite(uv[0]).all(-1)
    xy = np.nan_to_num(uv[:, sel]).astype(np.float32)
    return xy, vis[:, sel], xy[0].copy()


def run(ctx):
    from drops_core.preprocess.tracks import TrackerOptions, sample_queries, track_points

    p = ctx.params["provider"]
    mode = None  # opencv: "depth" (3D-aware) or "2d"
    T = ctx.scene.num_frames
    video = [ctx.scene.video_frame(t) for t in range(T)]
    masks = read_masks(ctx.input("masks"), split="video")
    mlist = [masks.get(("video", v.frame, v.view)) for v in video]
    if p == "oracle":
        ctx.log.warning("tracks: provider 'oracle' uses GROUND-TRUTH tracks (ablations only)")
        xy, vis, q = oracle_tracks(ctx.scene)
        conf = vis.astype(np.float32)
    else:
        if mlist[0] is None:
            raise InputError("tracks: the masks artifact has no frame-0 video mask to sample queries on")
        q = sample_queries(mlist[0], int(ctx.params["num_queries"]), seed=int(ctx.params["seed"]))
        frames = [v.load_image() for v in video]
        if p == "opencv":
            from drops_core.preprocess.tracks import track_points_depth

            extra = dict(ctx.params.get("depth_tracker") or {})
            fields = set(TrackerOptions.__dataclass_fields__)
            if set(extra) - fields:
                raise InputError(f"tracks.depth_tracker: unknown option(s) {sorted(set(extra) - fields)} "
                                 f"(TrackerOptions fields: {', '.join(sorted(fields))})")
            o = TrackerOptions(method=ctx.params["flow_method"], fb_abs=ctx.params["fb_abs"],
                               fb_rel=ctx.params["fb_rel"], refind=ctx.params["refind"], **extra)
            depth = read_depth(ctx.input("depth")) if ctx.params.get("use_depth", True) else {}
            ms = mlist if ctx.params["use_masks"] else None
            if depth and all(t in depth for t in range(T)):
                intr = [(v.camera.fx, v.camera.fy, v.camera.cx, v.camera.cy) for v in video]
                r = track_points_depth(frames, q, [depth[t] for t in range(T)], intr, masks=ms, options=o,
                                       progress=ctx.progress)
                mode = "depth"
            else:
                r = track_points(frames, q, masks=ms, options=o, progress=ctx.progress)
                mode = "2d"
            xy, vis, conf = r.xy, r.visible, r.confidence
        elif p in ("cotracker", "alltracker"):
            from drops_core.preprocess import adapters

            fn = adapters.cotracker_tracks if p == "cotracker" else adapters.alltracker_tracks
            xy, vis, conf = fn(frames, q, ctx.params.get("checkpoint"), ctx.device)
        else:
            raise InputError(f"unknown tracks provider '{p}' (known: opencv, oracle, cotracker, alltracker)")
    write_tracks(ctx.out, xy, vis, conf, q)
    ctx.record(provider=p, mode=mode, oracle=(p == "oracle"), num_queries=int(len(q)), frames=T,
               visible_fraction=float(vis.mean()))
