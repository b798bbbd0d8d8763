"""Preprocessing algorithms behind the ``masks``, ``depth``, ``tracks`` and ``cameras`` stages.

One concern per module: :mod:`flow` (dense optical flow), :mod:`tracks` (query sampling, chained point tracking),
:mod:`masks` (mask propagation and refinement), :mod:`depth` (stereo depth), :mod:`sfm` (pycolmap structure from
motion), :mod:`adapters` (learned-model adapters that load user-given local checkpoints), :mod:`metrics`
(evaluation against ground truth). Pixel convention everywhere: OpenCV, the centre of the top-left pixel is (0, 0).
"""
