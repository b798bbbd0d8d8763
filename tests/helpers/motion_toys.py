"""The motion fit's toys (tests/motion/): a differentiable soft-splat test double for the rasteriser and a tiny
two-view canonical grid translating over a few frames (its frames rendered by that double)."""

import torch

from drops_core.canonical_grids import CanonicalGrids
from drops_core.motion import FrameData


class SoftSplatOutput:
    def __init__(self, features, depth, alpha):
        self.features, self.depth, self.alpha, self.meta = features, depth, alpha, {}


def soft_splat_render_fn(means, quats, scales, opacities, features, K, w2c, width, height, background=None, **kw):
    """TEST DOUBLE for drops_core.render.rasterize: order-independent differentiable splat
    (isotropic 1 px Gaussian footprints, normalised blend, alpha = 1 - exp(-sum w))."""
    K, w2c = K.reshape(3, 3), w2c.reshape(4, 4)
    cam = means @ w2c[:3, :3].T + w2c[:3, 3]  # [N, 3]
    uv = cam @ K.T
    xy = uv[:, :2] / uv[:, 2:].clamp(min=1e-6)  # [N, 2]
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=means.dtype), torch.arange(width, dtype=means.dtype), indexing="ij"
    )
    pix = torch.stack([xs, ys], -1).reshape(-1, 2)  # [P, 2]
    d2 = ((pix[:, None] - xy[None]) ** 2).sum(-1)  # [P, N]
    w = opacities[None] * torch.exp(-0.5 * d2)
    ws = w.sum(-1, keepdim=True)  # [P, 1]
    alpha = 1 - torch.exp(-ws)
    feat = alpha * (w @ features) / ws.clamp(min=1e-8)
    depth = (w @ cam[:, 2:]) / ws.clamp(min=1e-8)
    if background is not None:
        feat = feat + (1 - alpha) * background
    r = lambda x: x.reshape(1, height, width, -1)  # noqa: E731
    return SoftSplatOutput(r(feat), r(depth), r(alpha))


def toy_problem(seed=0, T=4):
    g = torch.Generator().manual_seed(seed)
    V, H, W = 2, 10, 10
    ys, xs = torch.meshgrid(torch.linspace(-0.5, 0.5, H), torch.linspace(-0.5, 0.5, W), indexing="ij")
    pos = torch.stack([xs, ys, torch.zeros_like(xs)], -1)[None].repeat(V, 1, 1, 1)
    pos[1, ..., 2] = 0.05
    mask = torch.ones(V, H, W, dtype=torch.bool)
    mask[:, :2, :2] = False
    grids = CanonicalGrids.from_tensors(
        pos,
        mask,
        colors=torch.rand(V, H, W, 3, generator=g),
        scales=torch.full((V, H, W), 0.03),
        features=torch.rand(V, H, W, 6, generator=g),
        dedup_masks=torch.rand(3, V, H, W, generator=g) > 0.3,
    )
    K = torch.tensor([[16.0, 0, 7.5], [0, 16.0, 7.5], [0, 0, 1]])
    w2c = torch.eye(4)
    w2c[2, 3] = 2.0
    Wi = Hi = 16
    frames = []
    gt_means = grids.flat_positions()
    cols = grids.flat_colors()
    N = gt_means.shape[0]
    quats = torch.zeros(N, 4)
    quats[:, 0] = 1
    ref = soft_splat_render_fn(gt_means, quats, None, torch.full((N,), 0.98), cols, K, w2c, Wi, Hi)
    query = torch.tensor([[4.0, 5.0], [8.0, 8.0], [11.0, 9.0]])
    for t in range(T):
        shift = torch.tensor([0.04 * t, -0.02 * t, 0.0])
        out = soft_splat_render_fn(gt_means + shift, quats, None, torch.full((N,), 0.98), cols, K, w2c, Wi, Hi)
        frames.append(
            FrameData(
                t=t,
                image=out.features[0].detach(),
                K=K,
                w2c=w2c,
                mask=(ref.alpha[0, ..., 0] > 0.5),
                depth=out.depth[0, ..., 0].detach() * (out.alpha[0, ..., 0] > 0.5),
                video_K=K.expand(T, 3, 3),
                video_w2c=w2c.expand(T, 4, 4),
                query_xy=query,
                query_frame=torch.zeros(3, dtype=torch.long),
                track_xy=query + shift[:2] * 16 / 2.0,
                visible=torch.ones(3, dtype=torch.bool),
                confidence=torch.ones(3),
            )
        )
    return grids, frames
