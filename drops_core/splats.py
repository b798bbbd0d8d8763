"""The paper's fixed splat of a grid Gaussian (Sec. 3.1): isotropic std s = D / f · ``SCALE_FACTOR`` for a pixel at
depth D in a view of focal length f, and opacity ``OPACITY``. No imports: the params
modules use these too (dmp_fit.opacity's default), as do drops_core.canonical_grids and the canonical stages."""

SCALE_FACTOR = 0.95  # s = depth / f · 0.95
OPACITY = 0.98
