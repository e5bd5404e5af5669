"""Joint vehicle localization and pallet mapping for the forklift (paper section 4.1.1).

:class:`PalletMapper` fuses wheel odometry, RTK-GNSS and track-free pallet detections in
an iSAM2 factor graph (gtsam); :mod:`.evaluation` scores its trajectory and pallet map
against simulator truth. The input records live in :mod:`.measurements`.
"""

from bop_forklift_adapt.localization.association import (
    AssociationDecision,
    associate_frame,
    chi_square_gate,
    mahalanobis_squared,
)
from bop_forklift_adapt.localization.evaluation import (
    LocalizationError,
    PalletError,
    PalletMapError,
    localization_error,
    pallet_map_error,
    rigid_alignment,
    wrap_angle,
)
from bop_forklift_adapt.localization.mapper import (
    FrameReport,
    MappedPallet,
    PalletMapper,
    PalletMapperConfig,
)
from bop_forklift_adapt.localization.measurements import (
    GnssFix,
    MeasurementError,
    OdometryIncrement,
    PalletDetection,
    RangeDependentDetectionNoise,
)

__all__ = [
    "AssociationDecision",
    "FrameReport",
    "GnssFix",
    "LocalizationError",
    "MappedPallet",
    "MeasurementError",
    "OdometryIncrement",
    "PalletDetection",
    "PalletError",
    "PalletMapError",
    "PalletMapper",
    "PalletMapperConfig",
    "RangeDependentDetectionNoise",
    "associate_frame",
    "chi_square_gate",
    "localization_error",
    "mahalanobis_squared",
    "pallet_map_error",
    "rigid_alignment",
    "wrap_angle",
]
