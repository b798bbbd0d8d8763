"""Preprocessing algorithms behind the ``masks``, ``depth``, ``tracks`` and ``cameras`` stages.

One concern per module: :mod:`flow` (dense optical flow), :mod:`tracks` (query sampling, chained point tracking),
:mod:`masks` (mask propagation and refinement), :mod:`depth` (stereo depth), :mod:`sfm` (pycolmap structure from
motion), :mod:`cameras` (the cameras providers: scene or SfM, scaled and aligned), :mod:`adapters` (learned-model
adapters that load user-given local checkpoints), :mod:`metrics` (evaluation against ground truth). The stage
providers are registries in :mod:`cameras`, :mod:`masks`, :mod:`depth` and :mod:`tracks`; artifact files are read
and written by drops_core.formats. Pixel convention everywhere: OpenCV, the centre of the top-left pixel is (0, 0).
"""
