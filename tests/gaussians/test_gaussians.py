import numpy as np
import torch

from drops_core.gaussians import GaussianSet


def _random_set(n=50):
    g = torch.Generator().manual_seed(0)
    return GaussianSet(
        means=torch.randn(n, 3, generator=g),
        quats=torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=-1),
        scales=torch.rand(n, 3, generator=g) * 0.1 + 1e-3,
        opacities=torch.rand(n, generator=g) * 0.9,
        colors=torch.rand(n, 3, generator=g),
        fg=torch.rand(n, generator=g),
    )


def test_parquet_roundtrip(tmp_path):
    a = _random_set()
    a.save(tmp_path / "g.parquet")
    b = GaussianSet.load(tmp_path / "g.parquet")
    for k in ("means", "quats", "scales", "opacities", "colors", "fg"):
        assert torch.equal(getattr(a, k), getattr(b, k)), k


def test_ply_roundtrip_standard_layout(tmp_path):
    from plyfile import PlyData

    a = _random_set()
    a.save_ply(tmp_path / "g.ply")
    names = [p.name for p in PlyData.read(str(tmp_path / "g.ply"))["vertex"].properties]
    assert names == [
        "x",
        "y",
        "z",
        "nx",
        "ny",
        "nz",
        "f_dc_0",
        "f_dc_1",
        "f_dc_2",
        "opacity",
        "scale_0",
        "scale_1",
        "scale_2",
        "rot_0",
        "rot_1",
        "rot_2",
        "rot_3",
    ]
    b = GaussianSet.load_ply(tmp_path / "g.ply")
    assert torch.allclose(a.means, b.means)
    assert torch.allclose(a.colors, b.colors, atol=1e-5)
    assert torch.allclose(a.opacities, b.opacities, atol=1e-5)
    assert torch.allclose(a.scales, b.scales, rtol=1e-5)
    assert np.allclose(a.quats.numpy(), b.quats.numpy(), atol=1e-6)


def test_dynamic_model_roundtrip(tmp_path):
    from drops_core.dynamic import DynamicModel

    c = _random_set(20)
    T = 4
    means = c.means[None] + torch.arange(T, dtype=torch.float32)[:, None, None] * 0.1
    quats = c.quats[None].repeat(T, 1, 1)
    DynamicModel(c, means, quats).save(tmp_path / "m")
    d = DynamicModel.load(tmp_path / "m")
    assert d.num_frames == T and torch.equal(d.means, means) and torch.equal(d.quats, quats)
    g2 = d.gaussians_at(2)
    assert torch.equal(g2.means, means[2]) and torch.equal(g2.colors, c.colors)
