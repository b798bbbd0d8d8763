"""The canonical model (paper Sec. 3.1): virtual stereo views of the pre-scan foreground, surface-aligned
Gaussians organised in per-view pixel grids, their photometric refinement and the de-duplication masks.

Modules: ``virtual_cameras`` (box + inward cameras), ``stereo`` (depth providers), ``features`` (DINOv2 adapter),
``splats`` (the fixed grid splat), ``grids`` (grid <-> Gaussians; the artifact itself is drops_core.formats.grids),
``refine``, ``colors``, ``dedup``, ``metrics``, ``steps`` / ``report`` (the stage's steps and its figures).
"""
