"""Pre-scan 3DGS: fit 3D Gaussians with a distilled foreground probability to the static pre-scan views.

Modules: ``views`` (the views as arrays, hold-out split, scene extent), ``init`` (depth back-projection /
visual-hull initialisation), ``densify`` (3DGS adaptive density control), ``trainer`` (the optimisation loop),
``from_ply`` (a user's trained 3DGS PLY instead of a fit), ``providers`` (the stage's provider registry: 3dgs |
ply), ``evaluate`` (masked PSNR, preview). The SSIM is drops_core.metrics.image.ssim.
"""
