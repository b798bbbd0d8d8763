"""Differentiable Gaussian rasteriser: ``rasterize(...) -> RasterOutput`` (see rasterize.py)."""

from .rasterize import BACKENDS, RasterOutput, rasterize, resolve_backend

__all__ = ["BACKENDS", "RasterOutput", "rasterize", "resolve_backend"]
