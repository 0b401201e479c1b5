"""Synthetic-array imaging: geometry from odometry, the motion gate, beamformers, image normalisation.

See ``docs/sar.md``. Pipeline::

    aperture, decision = accept_window(radar, frames, t0_s, v_FR_m_s, GatePreset.PAPER)
    if aperture is not None:
        img = make_beamformer(BeamformerKind.BACKPROJECTION)(aperture)
        x = model_input(img, radar)          # (64, 128) in [0, 1]
"""

from uavsar.sar.beamformers import (
    BEAMFORMERS,
    AngleGrid,
    Backprojection,
    Beamformer,
    BeamformerError,
    Capon,
    RobustCapon,
    BeamformerKind,
    CartesianGrid,
    CartesianImage,
    DelayAndSum,
    PolarImage,
    RangeWindow,
    make_beamformer,
    physical_array_image,
    range_compress,
)
from uavsar.sar.gate import GateConfig, GateDecision, GateError, GatePreset, accept_window, gate_window
from uavsar.sar.geometry import SyntheticAperture, build_aperture, wavenumber_two_way_rad_m
from uavsar.sar.imaging import (
    MODEL_SHAPE,
    ImagingError,
    ImagingLevels,
    LevelsPreset,
    model_input,
    normalise_db,
    normalised_image,
    resize_for_model,
    to_db,
)
from uavsar.sar.tapers import NO_WEIGHTING, ApertureWeighting, Taper
from uavsar.sar.detection import CfarConfig, CfarKind, PointCloud2D, cfar_2d, detect_points, detections_to_points
from uavsar.sar.reasons import RejectReason, WindowRejectedError
from uavsar.sar.autofocus import (
    AutofocusConfig,
    AutofocusKind,
    AutofocusRefusal,
    AutofocusResult,
    OdometryUncertainty,
)
from uavsar.sar.pipeline import FormedImage, form_image

__all__ = [
    "BEAMFORMERS", "AngleGrid", "Backprojection", "Beamformer", "BeamformerError", "BeamformerKind",
    "CartesianGrid", "CartesianImage", "DelayAndSum", "PolarImage", "RangeWindow", "make_beamformer",
    "physical_array_image", "range_compress", "GateConfig", "GateDecision", "GateError", "GatePreset",
    "accept_window", "gate_window", "SyntheticAperture", "build_aperture", "wavenumber_two_way_rad_m",
    "MODEL_SHAPE", "ImagingError", "ImagingLevels", "LevelsPreset", "model_input", "normalise_db",
    "normalised_image", "resize_for_model", "to_db", "RejectReason", "WindowRejectedError",
    "AutofocusConfig", "AutofocusKind", "AutofocusRefusal", "AutofocusResult", "OdometryUncertainty",
    "FormedImage", "form_image", "Capon", "RobustCapon", "NO_WEIGHTING", "ApertureWeighting", "Taper",
    "CfarConfig", "CfarKind", "PointCloud2D", "cfar_2d", "detect_points", "detections_to_points",
]
