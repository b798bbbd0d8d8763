"""In-the-wild pre-scans: align a mesh that was not captured with the video (an image-to-3D generator's output, a
photogrammetry scan, a CAD model) to video frame 0 and write it as a scene-format pre-scan (paper: "In-The-Wild
Videos", Appendix "Generated 3D Model Alignment").

Modules: ``render_mesh`` (pybullet TinyRenderer for an arbitrary textured / vertex-coloured mesh placed by a
similarity), ``matching`` (SIFT + ratio test + RANSAC; MASt3R adapter), ``select_view`` (candidate renders on a
sphere, scored against frame 0), ``align`` (lift to 3D, PnP + LM, iterative re-render refinement, scale from
depth), ``prescan`` (the aligned pre-scan scene and its report).
"""
