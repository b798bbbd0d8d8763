"""drops.motion: motion models (DMP U-Net, MLP, direct) and the DRoPS motion losses."""

from .base import DMPMotion, MotionModel
from .deform import (deform, identity_quats, quat_conjugate, quat_multiply, quat_normalize,
                     quat_rotate, quat_to_matrix)
from .direct import DirectMotion
from .encoding import positional_encoding, time_encoding
from .factory import MOTION_KINDS, build_motion_model
from .grids import CanonicalGrids
from .losses import (DEFAULT_WEIGHTS, coarse_isometry_loss, dense_isometry_loss, depth_loss,
                     photometric_loss, reprojected_depth_loss, rigidity_loss, sample_depth,
                     sample_map, track_loss)
from .mlp import MotionMLP
from .neighbours import (Neighbours, build_coarse_neighbours, build_dense_neighbours,
                         build_neighbours, coarse_subset, knn)
from .pconv import MaskedBatchNorm2d, PartialConv2d
from .ssim import ssim, ssim_map
from .trainer import FrameData, MotionTrainer
from .tracks import predicted_tracks, project, render_track_features, world_to_camera
from .unet import DeepMotionPrior

__all__ = [n for n in dir() if not n.startswith("_")]
