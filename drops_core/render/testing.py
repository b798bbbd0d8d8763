"""Random Gaussian scenes for tests and benchmarks (not used by the pipeline)."""

from __future__ import annotations

import math

import torch


def look_at_w2c(eye, target, up=(0.0, -1.0, 0.0), dtype=torch.float64) -> torch.Tensor:
    """OpenCV world-to-camera 4x4 (z forward, y down) looking from eye to target."""
    eye, target, up = (torch.tensor(v, dtype=dtype) for v in (eye, target, up))
    z = target - eye
    z = z / z.norm()
    x = torch.linalg.cross(z, up)
    x = x / x.norm()
    y = torch.linalg.cross(z, x)
    R = torch.stack([x, y, z])  # rows: camera axes in world
    w2c = torch.eye(4, dtype=dtype)
    w2c[:3, :3] = R
    w2c[:3, 3] = -R @ eye
    return w2c


def intrinsics(width, height, fov_deg=60.0, dtype=torch.float64, shift=(0.0, 0.0)) -> torch.Tensor:
    f = 0.5 * width / math.tan(math.radians(fov_deg) / 2)
    return torch.tensor(
        [[f, 0, (width - 1) / 2 + shift[0]], [0, f, (height - 1) / 2 + shift[1]], [0, 0, 1]], dtype=dtype
    )


def _apply_hard_cases(kinds, z, u, v, px_sigma, s_mult, r, rn, width: int, height: int, dtype) -> None:
    """Overwrite, in place, the depth / pixel target / pixel sigma / scale multiplier of each kind 1..7 of
    :func:`hard_scene` (kind 0 stays ordinary), drawing from ``r`` (uniform) and ``rn`` (normal) kind by kind."""
    for k in range(8):
        m = kinds == k
        cnt = int(m.sum())
        if k == 1:  # behind camera / around the near plane
            z[m] = torch.cat([-3 * r(cnt - cnt // 2), 0.02 * r(cnt // 2) - 0.005])[:cnt]
        elif k == 2:  # far off-screen
            u[m] = width * (3 + 2 * r(cnt)) * torch.sign(rn(cnt))
        elif k == 3:  # straddling the border
            u[m] = torch.where(
                r(cnt) < 0.5, torch.zeros(cnt, dtype=dtype) - 0.5, torch.full((cnt,), width - 0.5, dtype=dtype)
            ) + rn(cnt)
        elif k == 4:  # huge
            px_sigma[m] = width * (0.3 + r(cnt))
        elif k == 5:  # sub-pixel
            px_sigma[m] = 0.05 + 0.2 * r(cnt)
        elif k == 6:  # strongly anisotropic
            s_mult[m] = torch.tensor([30.0, 1.0, 0.1], dtype=dtype) * (0.5 + r(cnt, 1))
        elif k == 7:  # heavy overlap: stack at the image centre
            u[m] = width / 2 + rn(cnt)
            v[m] = height / 2 + rn(cnt)


def hard_scene(
    n: int = 300, d: int = 3, width: int = 40, height: int = 32, seed: int = 0, cameras: int = 1, dtype=torch.float64
):
    """Scene mixing every hard case: behind the camera / near plane, off-screen, straddling
    the border, huge, sub-pixel, strongly anisotropic, heavily overlapping opaque stacks.
    Camera at the origin looking down +z (plus extra cameras slightly rotated)."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g, dtype=dtype)  # noqa: E731
    rn = lambda *s: torch.randn(*s, generator=g, dtype=dtype)  # noqa: E731
    K = intrinsics(width, height, 60.0, dtype)
    f = float(K[0, 0])
    kinds = torch.arange(n) % 8
    z = 2 + 4 * r(n)
    # image-plane targets in pixels, spread a bit beyond the image
    u = (r(n) * 1.4 - 0.2) * width
    v = (r(n) * 1.4 - 0.2) * height
    px_sigma = 0.5 + 3 * r(n)
    s_mult = torch.ones(n, 3, dtype=dtype)
    _apply_hard_cases(kinds, z, u, v, px_sigma, s_mult, r, rn, width, height, dtype)
    x = (u - K[0, 2]) * z / f
    y = (v - K[1, 2]) * z / f
    means = torch.stack([x, y, z], -1)
    sig_world = px_sigma * z.abs().clamp(min=0.5) / f
    scales = sig_world[:, None] * s_mult * (0.7 + 0.6 * r(n, 3))
    quats = rn(n, 4)
    opac = 0.02 + 0.6 * r(n)
    opac[kinds == 4] = 0.02 + 0.1 * r(int((kinds == 4).sum()))
    opac[kinds == 7] = 0.9 + 0.09 * r(int((kinds == 7).sum()))
    feats = r(n, d)
    Ks = K[None].repeat(cameras, 1, 1)
    w2cs = [torch.eye(4, dtype=dtype)]
    for c in range(1, cameras):
        w2cs.append(look_at_w2c((0.3 * c, -0.2 * c, 0.0), (0.0, 0.0, 4.0), dtype=dtype))
    return dict(
        means=means,
        quats=quats,
        scales=scales,
        opacities=opac,
        features=feats,
        K=Ks,
        w2c=torch.stack(w2cs),
        width=width,
        height=height,
    )


def bench_scene(n: int, width: int, height: int, d: int = 3, seed: int = 0, dtype=torch.float32):
    """N Gaussians with on-screen footprints of 1-3 px std-dev, uniform over the image."""
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.rand(*s, generator=g, dtype=torch.float64)  # noqa: E731
    K = intrinsics(width, height, 60.0)
    f = float(K[0, 0])
    z = 2 + 4 * r(n)
    u, v = r(n) * width, r(n) * height
    means = torch.stack([(u - K[0, 2]) * z / f, (v - K[1, 2]) * z / f, z], -1)
    sig = (1 + 2 * r(n)) * z / f
    scales = sig[:, None] * (0.7 + 0.6 * r(n, 3))
    quats = torch.randn(n, 4, generator=g, dtype=torch.float64)
    opac = 0.1 + 0.8 * r(n)
    feats = r(n, d)
    out = dict(
        means=means,
        quats=quats,
        scales=scales,
        opacities=opac,
        features=feats,
        K=K[None],
        w2c=torch.eye(4, dtype=torch.float64)[None],
    )
    out = {k: t.to(dtype) for k, t in out.items()}
    out.update(width=width, height=height)
    return out
