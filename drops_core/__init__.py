"""drops: 4D reconstruction of a moving object from a static pre-scan plus a monocular video (DRoPS)."""

__version__ = "0.1.0"
