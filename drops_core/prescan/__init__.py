"""Pre-scan 3DGS: fit 3D Gaussians with a distilled foreground probability to the static pre-scan views.

Modules: ``init`` (depth back-projection / visual-hull initialisation), ``densify`` (3DGS adaptive density
control), ``ssim`` (differentiable SSIM), ``trainer`` (the optimisation loop), ``evaluate`` (masked PSNR).
"""
