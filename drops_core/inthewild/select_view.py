"""Pick the render of the mesh most similar to video frame 0.

Candidates: virtual cameras on a Fibonacci sphere (or the hemisphere above the mesh's ``up`` axis) around the
mesh's bounding-box centre, in mesh coordinates, with the video's intrinsics and image size, at the distance where
the rendered object covers about as many pixels as the object in frame 0. Score: the number of RANSAC-verified
(fundamental matrix) feature matches between frame 0 (inside its mask when the scene has one) and the render
(inside the render's mask), or — the default, far more discriminative on small objects, where random matches
already give ~20 fundamental-matrix inliers — the number of PnP-RANSAC inliers after lifting the render's matches
to 3D with its depth (6 DOF with known intrinsics instead of the fundamental matrix's 7 free parameters). The paper
ranks with VGGT; this is the CPU stand-in with a real matching score.

Conventions: OpenCV cameras, w2c 4×4 taking *mesh* coordinates to camera coordinates, mesh units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drops_core.cameras import Camera, look_at
from drops_core.inthewild.matching import Matches, verify_fundamental
from drops_core.inthewild.pnp import PnPResult, lift_to_3d, solve_pnp
from drops_core.inthewild.render_mesh import MeshRenderer


@dataclass
class Candidate:
    """One scored candidate render (camera in mesh coordinates; images [H, W, ...])."""

    index: int
    direction: np.ndarray  # [3] unit vector from the mesh centre to the camera, mesh frame
    camera: Camera
    rgb: np.ndarray
    depth: np.ndarray
    mask: np.ndarray
    matches: Matches  # ratio-test matches: a = video frame 0 pixels, b = render pixels
    f_inliers: int  # fundamental-matrix RANSAC inliers among them
    pnp: PnPResult | None  # PnP of the lifted matches (pose: mesh → video camera), None if it failed
    score: int  # f_inliers or pnp inliers (``score_by``)
    silhouette_iou: float = 0.0  # frame-0 mask IoU after distance / roll / centroid normalisation


def fibonacci_sphere(n: int, hemisphere: bool = False, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """n unit vectors [n, 3] spread evenly over the sphere, or over the half with ``dot(d, up) ≥ 0``."""
    i = np.arange(n) + 0.5
    z = 1.0 - i / n * (1.0 if hemisphere else 2.0)
    r = np.sqrt(np.clip(1.0 - z * z, 0.0, None))
    phi = i * np.pi * (3.0 - np.sqrt(5.0))
    d = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    u = np.asarray(up, dtype=np.float64)
    u = u / np.linalg.norm(u)
    a = np.cross([0.0, 0.0, 1.0], u)  # rotate +z onto up (Rodrigues)
    s, c = np.linalg.norm(a), float(u[2])
    if s < 1e-9:
        return d if c > 0 else d * np.array([1.0, -1.0, -1.0])
    k = a / s
    Kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    Rm = np.eye(3) + s * Kx + (1 - c) * Kx @ Kx
    return d @ Rm.T


def orbit_camera(like: Camera, centre: np.ndarray, direction: np.ndarray, distance: float) -> Camera:
    """A camera with ``like``'s intrinsics and size at ``centre + distance · direction`` looking at ``centre``."""
    d = np.asarray(direction, dtype=np.float64)
    up = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.95 else np.array([1.0, 0.0, 0.0])
    return Camera(
        like.fx, like.fy, like.cx, like.cy, look_at(centre + distance * d, centre, up), like.width, like.height
    )


def matching_distance(renderer: MeshRenderer, like: Camera, target_area: float | None, probes: int = 8) -> float:
    """Camera distance (mesh units) at which the mesh's mean rendered mask area over ``probes`` views equals
    ``target_area`` pixels (area ∝ 1 / distance²); with no target, the bounding sphere spans ~60 % of the image."""
    f = min(like.fx, like.fy)
    d0 = renderer.radius * f / (0.3 * min(like.width, like.height))
    if target_area is None or target_area <= 0:
        return d0
    areas = [
        renderer.render(orbit_camera(like, renderer.centre, d, d0), supersample=1)[2].sum()
        for d in fibonacci_sphere(probes)
    ]
    a0 = float(np.mean(areas))
    return max(d0 * np.sqrt(a0 / target_area), 1.2 * renderer.radius) if a0 > 0 else d0


def ring_directions(d: np.ndarray, angle_deg: float, k: int = 6) -> np.ndarray:
    """k unit vectors [k, 3] at ``angle_deg`` around the unit vector ``d`` (local refinement of a candidate)."""
    d = np.asarray(d, dtype=np.float64)
    a = np.cross(d, [1.0, 0.0, 0.0] if abs(d[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    th = np.deg2rad(angle_deg)
    phi = 2 * np.pi * np.arange(k) / k
    return np.cos(th) * d + np.sin(th) * (np.cos(phi)[:, None] * a + np.sin(phi)[:, None] * b)


def video_light_in_mesh(renderer: MeshRenderer, cam: Camera, video_cam: Camera) -> np.ndarray:
    """Light direction [3] in mesh axes that lights a candidate ``cam`` as the world light lights the video camera
    (same direction in camera axes), so a candidate near the true view is also shaded like frame 0."""
    return cam.w2c[:3, :3].T @ (video_cam.w2c[:3, :3] @ renderer.light_world)


def mask_moments(mask: np.ndarray):
    """(area px, centroid (x, y) [2], major-axis angle rad in image axes x right / y down) of a bool mask."""
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        return 0.0, np.zeros(2), 0.0
    c = np.array([xs.mean(), ys.mean()])
    cov = np.cov(np.stack([xs - c[0], ys - c[1]]))
    w, v = np.linalg.eigh(cov)
    return float(len(xs)), c, float(np.arctan2(v[1, 1], v[0, 1]))


def rolled(cam: Camera, phi: float) -> Camera:
    """``cam`` rolled about its optical axis so image points turn by ``phi`` rad about the principal point."""
    c, s = np.cos(phi), np.sin(phi)
    Rz = np.eye(4)
    Rz[:2, :2] = [[c, -s], [s, c]]
    return Camera(cam.fx, cam.fy, cam.cx, cam.cy, Rz @ cam.w2c, cam.width, cam.height)


def silhouette_iou(mask: np.ndarray, ref: np.ndarray, ref_centroid: np.ndarray) -> float:
    """IoU of ``mask`` shifted so its centroid lands on ``ref_centroid`` with ``ref`` (both [H, W] bool)."""
    import cv2

    a, c, _ = mask_moments(mask)
    if a == 0:
        return 0.0
    dx, dy = ref_centroid - c
    M = np.float32([[1, 0, dx], [0, 1, dy]])
    m = cv2.warpAffine(mask.astype(np.uint8), M, (mask.shape[1], mask.shape[0]), flags=cv2.INTER_NEAREST) > 0
    u = (m | ref).sum()
    return float((m & ref).sum() / u) if u else 0.0


def normalised_views(
    renderer: MeshRenderer, like: Camera, direction: np.ndarray, dist: float, video_mask: np.ndarray | None
):
    """Cameras for one candidate direction, normalised to frame 0's silhouette: the distance makes the rendered
    area equal the frame-0 mask area and the roll aligns the silhouettes' major axes (two options, 180° apart).
    → [(camera, silhouette IoU after centroid alignment)] (one un-normalised camera without a mask)."""
    cam = orbit_camera(like, renderer.centre, direction, dist)
    if video_mask is None or not video_mask.any():
        return [(cam, 0.0)]
    a_v, c_v, th_v = mask_moments(video_mask)
    a_c, _, _ = mask_moments(renderer.render(cam, supersample=1)[2])
    if a_c == 0:
        return [(cam, 0.0)]
    cam = orbit_camera(like, renderer.centre, direction, max(dist * np.sqrt(a_c / a_v), 1.05 * renderer.radius))
    _, _, th_c = mask_moments(renderer.render(cam, supersample=1)[2])
    out = []
    for phi in (th_v - th_c, th_v - th_c + np.pi):
        c = rolled(cam, phi)
        out.append((c, silhouette_iou(renderer.render(c, supersample=1)[2], video_mask, c_v)))
    return out


def score_candidates(
    renderer: MeshRenderer,
    video_img: np.ndarray,
    video_mask: np.ndarray | None,
    like: Camera,
    matcher,
    n: int = 96,
    hemisphere: bool = False,
    up=(0.0, 0.0, 1.0),
    ransac_px: float = 1.5,
    refine_top: int = 8,
    ring: int = 6,
    score_by: str = "pnp",
    pnp_px: float = 2.0,
    match_top: int = 24,
) -> list[Candidate]:
    """Candidate views, coarse to fine, best first.

    1. ``n`` directions on the sphere (hemisphere), each normalised to frame 0's silhouette (distance for equal
       area, roll aligning the major axes: :func:`normalised_views`) and ranked by silhouette IoU — renders only;
    2. ``ring`` extra directions around each of the ``refine_top`` best at half the lattice spacing;
    3. the ``match_top`` best camera options are matched against frame 0 and scored (``score_by``)."""
    if score_by not in ("pnp", "fundamental"):
        raise ValueError(f"score_by must be 'pnp' or 'fundamental', got {score_by!r}")
    area = None if video_mask is None else float(video_mask.sum())
    dist = matching_distance(renderer, like, area)
    options = []  # (iou, direction index, direction, camera)

    def add(d):
        k = len({o[1] for o in options})
        options.extend((iou, k, d, cam) for cam, iou in normalised_views(renderer, like, d, dist, video_mask))

    for d in fibonacci_sphere(n, hemisphere, up):
        add(d)
    spacing = np.degrees(np.sqrt((2.0 if hemisphere else 4.0) * np.pi / n))
    best_dirs = {}
    for o in sorted(options, key=lambda o: -o[0]):
        best_dirs.setdefault(o[1], o[2])
        if len(best_dirs) == refine_top:
            break
    for d0 in best_dirs.values():
        for d in ring_directions(d0, 0.5 * spacing, ring):
            add(d)
    options.sort(key=lambda o: -o[0])
    out = []
    for iou, k, d, cam in options[:match_top]:
        rgb, depth, mask = renderer.render(cam, light_mesh=video_light_in_mesh(renderer, cam, like))
        m = matcher(video_img, video_mask, rgb, mask)
        f_inl = int(verify_fundamental(m, ransac_px).sum())
        X, valid = lift_to_3d(m.b, depth, cam)
        res = solve_pnp(X[valid], m.a[valid], like.K, ransac_px=pnp_px) if f_inl >= 6 else None
        n_pnp = res.num_inliers if res is not None else 0
        out.append(Candidate(k, d, cam, rgb, depth, mask, m, f_inl, res, n_pnp if score_by == "pnp" else f_inl, iou))
    out.sort(key=lambda c: -c.score)
    return out
