"""trajectories.parquet (drops_core.formats.trajectories): schema, round trip, and DynamicModel's use of it."""

import pytest
import torch

from drops_core.dynamic import DynamicModel
from drops_core.formats.trajectories import TRAJECTORY_SCHEMA, read_trajectories, write_trajectories
from drops_core.gaussians import GaussianSet
from drops_core.io import read_table


def _poses(T=3, N=5, seed=0):
    g = torch.Generator().manual_seed(seed)
    means = torch.randn(T, N, 3, generator=g)
    quats = torch.nn.functional.normalize(torch.randn(T, N, 4, generator=g), dim=-1)
    return means, quats


def test_round_trip_is_exact_and_rows_are_frame_major(tmp_path):
    means, quats = _poses()
    path = write_trajectories(tmp_path / "trajectories.parquet", means, quats)
    table = read_table(path)
    assert table.schema.equals(TRAJECTORY_SCHEMA, check_metadata=False)
    assert table.column("frame").to_pylist() == [0] * 5 + [1] * 5 + [2] * 5
    assert table.column("gaussian").to_pylist()[:6] == [0, 1, 2, 3, 4, 0]
    back_means, back_quats = read_trajectories(path)
    assert torch.equal(back_means, means) and torch.equal(back_quats, quats)
    wider, _ = read_trajectories(path, num_gaussians=7)  # Gaussians without rows stay at zero
    assert wider.shape == (3, 7, 3) and torch.equal(wider[:, :5], means) and not wider[:, 5:].any()


def test_dynamic_model_saves_and_loads_through_the_format(tmp_path):
    means, quats = _poses(T=2, N=4, seed=1)
    canonical = GaussianSet(
        means[0], quats[0], torch.full((4, 3), 0.01), torch.full((4,), 0.9), torch.rand(4, 3), torch.ones(4)
    )
    DynamicModel(canonical, means, quats).save(tmp_path)
    assert torch.equal(read_trajectories(tmp_path / "trajectories.parquet")[0], means)
    loaded = DynamicModel.load(tmp_path)
    assert loaded.num_frames == 2 and torch.equal(loaded.quats, quats)
    assert torch.equal(loaded.gaussians_at(1).means, means[1])


def test_float64_poses_are_stored_as_float32(tmp_path):
    means, quats = _poses()
    write_trajectories(tmp_path / "t.parquet", means.double(), quats.double())
    back, _ = read_trajectories(tmp_path / "t.parquet")
    assert back.dtype == torch.float32 and torch.equal(back, means)
    with pytest.raises(ValueError):
        write_trajectories(tmp_path / "bad.parquet", means[0], quats[0])  # [N, 3]: not [T, N, 3]
