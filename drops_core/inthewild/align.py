"""Align a mesh to video frame 0: lift the render's matches to 3D with its depth, PnP + RANSAC, Levenberg–Marquardt
refinement, re-render-and-rematch rounds, then the scale from depth.

Conventions: OpenCV cameras; a *pose* ``P`` is a 4×4 rigid transform from mesh coordinates to the video camera's
frame (``x_cam = R X + t``); metres in the world, mesh units in the mesh file.

Scale. PnP on an unscaled mesh (true world size = s × mesh size) finds ``P = [R | t]`` with the true camera-frame
points ``x_true = s (R X + t)``: projection is invariant to scaling camera coordinates about the camera centre,
so the image only fixes ``t`` up to that factor and the mesh's apparent size is explained by its depth. The
rendered depth of the unscaled posed mesh is therefore ``z / s`` at every pixel, and
``s = median(z_video / z_render)`` over pixels inside both masks. The similarity mesh → world is then
``S = c2w_video · diag(s, s, s, 1) · P`` — the scale is applied about the video camera's centre.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from drops_core.cameras import Camera, invert_rigid
from drops_core.errors import InputError
from drops_core.inthewild.pnp import lift_to_3d, solve_pnp
from drops_core.inthewild.render_mesh import MeshRenderer, decompose_similarity
from drops_core.inthewild.select_view import score_candidates


class AlignmentError(InputError):
    """The mesh could not be aligned reliably (too few inliers, large reprojection error, poor overlap).
    ``report`` holds what was measured."""

    def __init__(self, message: str, report: dict):
        super().__init__(message)
        self.report = report


def scale_from_depth(
    video_depth: np.ndarray,
    video_mask: np.ndarray | None,
    render_depth: np.ndarray,
    render_mask: np.ndarray,
    erode: int = 1,
) -> tuple[float, int, float]:
    """Median of ``video_depth / render_depth`` over pixels where both are valid and inside both masks (eroded by
    ``erode`` pixels, away from silhouette edges) → (scale, pixels used, relative spread = MAD / median)."""
    m = (render_depth > 0) & (video_depth > 0) & render_mask
    if video_mask is not None:
        m &= video_mask
    if erode > 0:
        k = np.ones((2 * erode + 1, 2 * erode + 1), np.uint8)
        eroded = cv2.erode(m.astype(np.uint8), k).astype(bool)
        m = eroded if eroded.sum() >= 20 else m
    if m.sum() == 0:
        return float("nan"), 0, float("nan")
    r = video_depth[m].astype(np.float64) / render_depth[m].astype(np.float64)
    s = float(np.median(r))
    return s, int(m.sum()), float(np.median(np.abs(r - s)) / s)


def mask_iou(a: np.ndarray, b: np.ndarray) -> float:
    """Intersection over union of two bool masks (0 when both are empty)."""
    u = (a | b).sum()
    return float((a & b).sum() / u) if u else 0.0


@dataclass(frozen=True)
class AlignConfig:
    """Parameters of :func:`align_mesh` (pixels are video pixels)."""

    candidates: int = 96  # candidate renders for view selection
    hemisphere: bool = False  # candidates only on the hemisphere above ``up`` (mesh frame)
    up: tuple = (0.0, 0.0, 1.0)
    score_by: str = "pnp"  # candidate score: "pnp" (PnP-RANSAC inliers) or "fundamental" (F inliers)
    verify_top: int = 6  # best candidates tried as pose hypotheses (one re-render round each)
    rounds: int = 5  # at most this many re-render-at-estimate-and-rematch rounds
    converged_deg: float = 0.02  # stop refining once a round turns the pose by less than this
    ransac_px: float = 2.0  # PnP RANSAC inlier threshold
    min_inliers: int = 30  # fail below this many final PnP inliers
    max_reproj_px: float = 1.5  # fail above this RMS inlier reprojection error
    min_mask_iou: float = 0.5  # fail when the aligned mesh's silhouette overlaps frame 0's mask less
    scale: float | None = None  # known scale (mesh units → metres); required when the video has no depth


@dataclass
class Alignment:
    """Result: ``mesh_to_world`` 4×4 similarity, its (R, t, s), the final frame-0 pose and a JSON-able report."""

    mesh_to_world: np.ndarray
    R: np.ndarray
    t: np.ndarray
    s: float
    pose: np.ndarray
    report: dict = field(default_factory=dict)


def _pnp_on(render_cam: Camera, depth, matches, K, guess, cfg: AlignConfig):
    """Lift the render-side matches to 3D with the render's depth and solve PnP from ``guess`` →
    (PnPResult or None, number of matches with valid depth)."""
    X, valid = lift_to_3d(matches.b, depth, render_cam)
    res = solve_pnp(X[valid], matches.a[valid], K, guess, cfg.ransac_px)
    return res, int(valid.sum())


def _posed_camera(video_cam: Camera, pose: np.ndarray) -> Camera:
    """The video camera's intrinsics with ``pose`` (mesh → camera) as extrinsics: a camera in mesh coordinates."""
    return Camera(video_cam.fx, video_cam.fy, video_cam.cx, video_cam.cy, pose, video_cam.width, video_cam.height)


def _refine_round(renderer, pose, video_img, video_mask, video_cam, matcher, cfg):
    """Render the unscaled mesh at ``pose`` in the video camera (world light), re-match, re-solve PnP from
    ``pose`` → (PnPResult or None, matches, lifted count)."""
    S = invert_rigid(video_cam.w2c) @ pose  # rigid mesh → world at unit scale (lighting only)
    rgb, depth, mask = renderer.render(video_cam, S)
    m = matcher(video_img, video_mask, rgb, mask)
    res, n_valid = _pnp_on(_posed_camera(video_cam, pose), depth, m, video_cam.K, pose, cfg)
    return res, len(m), n_valid


def align_mesh(
    renderer: MeshRenderer,
    video_img: np.ndarray,
    video_mask: np.ndarray | None,
    video_depth: np.ndarray | None,
    video_cam: Camera,
    matcher,
    cfg: AlignConfig = AlignConfig(),
    log=None,
) -> Alignment:
    """Align the renderer's mesh to frame 0 (``video_img`` [H, W, 3] uint8, optional mask [H, W] bool and metric
    depth [H, W], camera ``video_cam``). Raises :class:`AlignmentError` when the result is unreliable."""
    log = log or (lambda msg: None)
    cv2.setRNGSeed(0)  # deterministic RANSAC
    report = {
        "matcher": getattr(matcher, "name", type(matcher).__name__),
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in cfg.__dict__.items()},
    }
    frame0 = (video_img, video_mask, video_cam, matcher)
    best, best_res, first_round = _choose_hypothesis(renderer, frame0, cfg, report, log)
    pose, last = _refine_pose(renderer, frame0, best, best_res, first_round, cfg, report, log)
    s, iou = _measure_scale(renderer, video_cam, video_mask, video_depth, pose, cfg, report)

    S = invert_rigid(video_cam.w2c) @ np.diag([s, s, s, 1.0]) @ pose
    R, t, s = decompose_similarity(S)
    report["similarity"] = {"R": R.tolist(), "t": t.tolist(), "s": s, "mesh_to_world": S.tolist()}
    _require_reliable(last, iou, cfg, report)
    return Alignment(S, R, t, s, pose, report)


def _choose_hypothesis(renderer, frame0, cfg: AlignConfig, report: dict, log):
    """View selection: candidates ranked by their score; the best few become pose hypotheses (their PnP pose),
    each refined once at its estimate; the hypothesis with the most inliers after that round wins →
    (its candidate, its PnP result, its first refinement round (PnPResult or None, matches, lifted count))."""
    video_img, video_mask, video_cam, matcher = frame0
    cands = score_candidates(
        renderer,
        video_img,
        video_mask,
        video_cam,
        matcher,
        cfg.candidates,
        cfg.hemisphere,
        cfg.up,
        score_by=cfg.score_by,
        pnp_px=cfg.ransac_px,
    )
    report["candidates"] = [
        {
            "index": c.index,
            "direction": c.direction.round(4).tolist(),
            "f_inliers": c.f_inliers,
            "pnp_inliers": c.pnp.num_inliers if c.pnp else 0,
            "silhouette_iou": round(c.silhouette_iou, 4),
        }
        for c in cands[: max(cfg.verify_top, 5)]
    ]
    hyps = []
    for c in cands[: cfg.verify_top]:
        res0 = c.pnp
        if res0 is None or res0.num_inliers < 6:
            continue
        res1, n_m, n_valid = _refine_round(renderer, res0.pose, video_img, video_mask, video_cam, matcher, cfg)
        score = res1.num_inliers if res1 is not None else res0.num_inliers
        hyps.append((score, c, res0, res1, n_m, n_valid))
        log(
            f"hypothesis view {c.index}: {c.f_inliers} F-verified, PnP {res0.num_inliers} inliers, after one "
            f"re-render {score}"
        )
    report["hypotheses"] = [
        {"view": h[1].index, "f_inliers": h[1].f_inliers, "pnp_inliers": h[2].num_inliers, "refined_inliers": h[0]}
        for h in hyps
    ]
    if not hyps:
        report["failure"] = "no candidate view gave a PnP solution"
        raise AlignmentError(
            f"mesh alignment failed: no candidate render matched video frame 0 well enough "
            f"(best candidate score: {cands[0].score if cands else 0}); check that the mesh "
            f"is textured like the object, or try more candidates",
            report,
        )
    _, best, best_res, res1, n_m, n_valid = max(hyps, key=lambda h: h[0])
    report["chosen_view"] = {
        "index": best.index,
        "direction": best.direction.round(4).tolist(),
        "f_inliers": best.f_inliers,
        "pnp_inliers": best_res.num_inliers,
    }
    return best, best_res, (res1, n_m, n_valid)


def _refine_pose(renderer, frame0, best, best_res, first_round, cfg: AlignConfig, report: dict, log):
    """Refinement: render at the estimate in the video camera, re-match, re-solve (round 1 is ``first_round``,
    done during view selection), until a round turns the pose by less than ``converged_deg`` or loses half the
    inliers → (pose, its PnPResult); the rounds and the final reprojection error go to ``report``."""
    video_img, video_mask, video_cam, matcher = frame0
    res1, n_m, n_valid = first_round
    rounds = [
        {
            "round": 0,
            "view": best.index,
            "matches": len(best.matches),
            "inliers": best_res.num_inliers,
            "rms_px": round(best_res.rms_px, 4),
            "median_px": round(best_res.median_px, 4),
        }
    ]
    pose, last = best_res.pose, best_res
    for k in range(1, cfg.rounds + 1):
        if k > 1:
            res1, n_m, n_valid = _refine_round(renderer, pose, video_img, video_mask, video_cam, matcher, cfg)
        res = res1
        entry = {"round": k, "matches": n_m, "lifted": n_valid}
        if res is None or res.num_inliers < last.num_inliers * 0.5:
            entry["kept_previous"] = True
            rounds.append(entry)
            break
        dR = res.pose[:3, :3] @ pose[:3, :3].T
        turn = float(np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))))
        shift = float(np.linalg.norm(res.pose[:3, 3] - pose[:3, 3]) / max(np.linalg.norm(pose[:3, 3]), 1e-12))
        pose, last = res.pose, res
        entry.update(
            inliers=res.num_inliers,
            rms_px=round(res.rms_px, 4),
            median_px=round(res.median_px, 4),
            turn_deg=round(turn, 4),
            shift_rel=round(shift, 6),
        )
        rounds.append(entry)
        log(f"round {k}: {n_m} matches, {res.num_inliers} inliers, {res.rms_px:.2f} px RMS, turned {turn:.3f} deg")
        if turn < cfg.converged_deg and shift < 1e-3:
            break
    report["rounds"] = rounds
    report["inliers"] = last.num_inliers
    report["reprojection_rms_px"] = round(last.rms_px, 4)
    report["reprojection_median_px"] = round(last.median_px, 4)
    return pose, last


def _measure_scale(
    renderer, video_cam: Camera, video_mask, video_depth, pose, cfg: AlignConfig, report: dict
) -> tuple[float, float | None]:
    """The scale (given in ``cfg.scale``, else from depth, see :func:`scale_from_depth`) and the silhouette IoU
    of the mesh rendered at ``pose`` with frame 0's mask (None without a mask)."""
    _, rdepth, rmask = renderer.render(_posed_camera(video_cam, pose))
    iou = mask_iou(rmask, video_mask) if video_mask is not None else None
    report["mask_iou"] = None if iou is None else round(iou, 4)
    if cfg.scale is not None:
        s, n_px, spread = float(cfg.scale), 0, 0.0
        report["scale_source"] = "given"
    elif video_depth is None:
        raise InputError(
            "the video has no depth for frame 0, so the mesh's scale cannot be measured; pass the "
            "scale (mesh units → metres) with --scale"
        )
    else:
        s, n_px, spread = scale_from_depth(video_depth, video_mask, rdepth, rmask)
        report["scale_source"] = "depth"
        if not np.isfinite(s) or s <= 0:
            raise AlignmentError(
                "mesh alignment failed: the aligned mesh does not overlap the frame-0 depth, so "
                "no scale can be measured",
                report,
            )
    report["scale"] = {"s": s, "pixels": n_px, "relative_spread": spread}
    return s, iou


def _require_reliable(last, iou: float | None, cfg: AlignConfig, report: dict) -> None:
    """Raise :class:`AlignmentError` when the final PnP has too few inliers or too large an error, or the
    silhouette overlaps frame 0's mask too little; sets ``report["ok"]``."""
    problems = []
    if last.num_inliers < cfg.min_inliers:
        problems.append(f"{last.num_inliers} PnP inliers < min_inliers {cfg.min_inliers}")
    if last.rms_px > cfg.max_reproj_px:
        problems.append(f"reprojection RMS {last.rms_px:.2f} px > max_reproj_px {cfg.max_reproj_px}")
    if iou is not None and iou < cfg.min_mask_iou:
        problems.append(f"silhouette IoU with the frame-0 mask {iou:.2f} < min_mask_iou {cfg.min_mask_iou}")
    report["ok"] = not problems
    if problems:
        report["failure"] = "; ".join(problems)
        raise AlignmentError(
            "mesh alignment is unreliable, refusing to write a pre-scan from it: "
            + "; ".join(problems)
            + ". Use a mesh textured like the object, a larger video "
            "resolution, or lower the threshold knowingly.",
            report,
        )
