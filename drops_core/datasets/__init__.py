"""Dataset adapters: each writes scene format v1 (docs/scene-format.md) from a source layout.

``panoptic`` (Dynamic3DGaussians layout, optional TAP-Vid-3D tracks), ``meshseq`` (per-frame meshes, rendered with
the paper's protocol), ``urdf`` (articulated URDF posed over time), ``video`` (a casual capture, COLMAP cameras).
"""
