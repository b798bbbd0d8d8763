"""The canonical model (paper Sec. 3.1): virtual stereo views of the pre-scan foreground, surface-aligned
Gaussians organised in per-view pixel grids, their photometric refinement and the de-duplication masks.

Modules: ``virtual_cameras`` (box + inward cameras), ``stereo`` (depth providers), ``features`` (DINOv2 adapter),
``grids`` (grid <-> Gaussians; the grid type is drops_core.canonical_grids, the fixed splat drops_core.splats, the
artifact's reader and writer drops_core.formats.grids), ``refine``, ``colors``, ``dedup``, ``metrics``, ``steps`` /
``report`` (the stage's steps and its figures).
"""
