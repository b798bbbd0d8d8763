"""Nearest-neighbour structures for the isometry / rigidity losses (built once)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor


@dataclass
class Neighbours:
    """Anchor i = ``anchors[a]`` has neighbours ``index[a, :]`` (flat Gaussian ids) with
    weights ``weight[a, :]``; ``length_scale`` is the unit of distance the losses use."""

    anchors: Tensor  # [P] int64
    index: Tensor  # [P, k] int64
    weight: Tensor  # [P, k] float32
    length_scale: float = 1.0

    @property
    def k(self) -> int:
        return self.index.shape[1]

    def to(self, device) -> Neighbours:
        return Neighbours(self.anchors.to(device), self.index.to(device), self.weight.to(device), self.length_scale)


def knn(positions: Tensor, k: int, subset: Tensor | None = None) -> tuple[Tensor, Tensor, Tensor]:
    """k nearest neighbours (excluding self) of each point of ``subset`` among ``subset``
    (all points if None).  Returns (anchors [P], index [P, k] flat ids, dist [P, k])."""
    pos = positions.detach().cpu().double().numpy()
    anchors = torch.arange(pos.shape[0]) if subset is None else torch.as_tensor(subset).long().cpu()
    cand = pos[anchors.numpy()]
    P = cand.shape[0]
    k = int(min(k, P - 1))
    if k < 1:
        return anchors, torch.zeros(P, 0, dtype=torch.long), torch.zeros(P, 0)
    d, j = cKDTree(cand).query(cand, k=k + 1)
    d, j = np.atleast_2d(d)[:, 1:], np.atleast_2d(j)[:, 1:]  # drop self
    index = anchors[torch.from_numpy(j.astype(np.int64))]  # [P, k]
    return anchors, index, torch.from_numpy(d).float()


def build_neighbours(
    positions: Tensor,
    k: int,
    subset: Tensor | None = None,
    features: Tensor | None = None,
    beta: float | None = None,
    length_scale: float = 1.0,
) -> Neighbours:
    """Neighbour structure over ``positions`` [N, 3] (metres).

    Weights: ``features`` [N, F] given -> cosine similarity clamped at 0 (coarse terms);
    ``beta`` given -> exp(-beta (d / length_scale)^2) (dense isometry); both -> product;
    neither -> 1.
    """
    anchors, index, dist = knn(positions, k, subset)
    w = torch.ones_like(dist)
    if features is not None:
        f = torch.nn.functional.normalize(features.detach().float().cpu(), dim=-1)
        cos = (f[anchors][:, None, :] * f[index]).sum(-1)  # [P, k]
        w = w * cos.clamp(min=0.0)
    if beta is not None:
        w = w * torch.exp(-beta * (dist / length_scale) ** 2)
    dev = positions.device
    return Neighbours(anchors.to(dev), index.to(dev), w.to(dev), float(length_scale))


def coarse_subset(n: int, fraction: float, min_points: int, generator: torch.Generator | None = None) -> Tensor:
    """Random subset [P] (sorted) of max(min_points, fraction * n) Gaussian ids (<= n)."""
    P = int(min(n, max(min_points, round(fraction * n))))
    return torch.randperm(n, generator=generator)[:P].sort().values


def build_coarse_neighbours(
    positions: Tensor,
    features: Tensor | None = None,
    *,
    fraction: float,
    min_points: int,
    k_fraction: float,
    min_k: int,
    length_scale: float = 1.0,
    generator: torch.Generator | None = None,
) -> Neighbours:
    """The coarse set: ``fraction`` of the Gaussians (at least ``min_points``; the paper: 1 %), each with
    k = ``k_fraction`` of the subset as neighbours (at least ``min_k``; the paper: 1 %), DINO cosine weights (1
    without features)."""
    sub = coarse_subset(positions.shape[0], fraction, min_points, generator)
    k = max(int(min_k), int(round(k_fraction * sub.numel())))
    return build_neighbours(positions, k, subset=sub, features=features, length_scale=length_scale)


def build_dense_neighbours(positions: Tensor, *, k: int, beta: float, length_scale: float = 1.0) -> Neighbours:
    """The dense set: the k nearest neighbours of every Gaussian (the paper: 200), weights
    exp(-beta d^2) with d in units of ``length_scale`` (see losses.dense_isometry_loss)."""
    return build_neighbours(positions, k, beta=beta, length_scale=length_scale)
