"""Localization and pallet-map errors against simulator ground truth.

- :func:`localization_error`: absolute trajectory error (ATE) of estimated vehicle poses
  against true ones at the same instants, in the ``map`` frame (metres, radians),
  optionally after the best rigid alignment (Kabsch / Umeyama without scale).
- :func:`pallet_map_error`: estimated pallets matched one-to-one to true pallets by
  position (Hungarian method, within ``match_radius_m``), with per-pallet position and
  yaw errors, missed true pallets and spurious estimated ones.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict
from scipy.optimize import linear_sum_assignment
from scipy.spatial.transform import Rotation

from bop_core.geometry import Pose
from bop_forklift_adapt.localization.gtsam_bridge import yaw_of
from bop_forklift_adapt.localization.measurements import MeasurementError


def wrap_angle(angle_rad: float | np.ndarray, period_rad: float = 2 * np.pi
               ) -> float | np.ndarray:
    """``angle_rad`` wrapped into ``[-period/2, period/2)`` (period 2 pi, or pi for a
    pallet whose two ends are alike)."""
    return (np.asarray(angle_rad) + period_rad / 2) % period_rad - period_rad / 2


class LocalizationError(BaseModel):
    """Trajectory error statistics: ``ate_rmse_m`` is the RMS position error (metres)."""

    model_config = ConfigDict(frozen=True)
    pose_count: int
    aligned: bool
    ate_rmse_m: float
    mean_position_error_m: float
    max_position_error_m: float
    yaw_rmse_rad: float
    max_yaw_error_rad: float


class PalletError(BaseModel):
    """Error of one estimated pallet against the true pallet it was matched to."""

    model_config = ConfigDict(frozen=True)
    truth_name: str
    estimate_name: str
    position_error_m: float
    horizontal_error_m: float
    yaw_error_rad: float


class PalletMapError(BaseModel):
    """Per-pallet errors plus summary; ``missed`` true pallets, ``spurious`` estimates."""

    model_config = ConfigDict(frozen=True)
    pallets: list[PalletError]
    missed: list[str]
    spurious: list[str]
    mean_position_error_m: float
    max_position_error_m: float
    max_yaw_error_rad: float


def _positions(poses: Sequence[Pose]) -> np.ndarray:
    return np.array([p.translation for p in poses], dtype=float).reshape(-1, 3)


def rigid_alignment(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation (3, 3) and translation (3,) minimising ``sum |R s_i + t - t_i|^2`` (Kabsch)."""
    src = np.asarray(source, dtype=float)
    dst = np.asarray(target, dtype=float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3 or len(src) < 3:
        raise MeasurementError(f"alignment needs two (N, 3) point sets with N >= 3, got "
                               f"{src.shape} and {dst.shape}")
    src_mean, dst_mean = src.mean(axis=0), dst.mean(axis=0)
    cross = (dst - dst_mean).T @ (src - src_mean)
    u, _, vt = np.linalg.svd(cross)
    sign = np.sign(np.linalg.det(u @ vt)) or 1.0
    rotation = u @ np.diag([1.0, 1.0, sign]) @ vt
    return rotation, dst_mean - rotation @ src_mean


def localization_error(estimated: Sequence[Pose], truth: Sequence[Pose],
                       align: bool = False) -> LocalizationError:
    """ATE of ``estimated`` against ``truth`` (same length, pose ``i`` at the same instant).

    With ``align=True`` the estimate is first moved by the best rigid transform (for
    estimates without a global reference; the GNSS-anchored mapper needs none).
    """
    if len(estimated) != len(truth) or not estimated:
        raise MeasurementError(f"localization_error needs equally long, non-empty "
                               f"sequences, got {len(estimated)} estimated and {len(truth)} "
                               "true poses")
    poses = list(estimated)
    if align:
        rotation, translation = rigid_alignment(_positions(poses), _positions(truth))
        correction = Pose.from_rotation(Rotation.from_matrix(rotation), translation)
        poses = [correction @ p for p in poses]
    errors = np.linalg.norm(_positions(poses) - _positions(truth), axis=1)
    yaw_errors = np.abs(np.array([wrap_angle(yaw_of(e) - yaw_of(t))
                                  for e, t in zip(poses, truth, strict=True)]))
    return LocalizationError(
        pose_count=len(truth), aligned=align, ate_rmse_m=float(np.sqrt(np.mean(errors**2))),
        mean_position_error_m=float(errors.mean()), max_position_error_m=float(errors.max()),
        yaw_rmse_rad=float(np.sqrt(np.mean(yaw_errors**2))),
        max_yaw_error_rad=float(yaw_errors.max()))


def pallet_map_error(estimated: Mapping[str, Pose], truth: Mapping[str, Pose],
                     match_radius_m: float = 0.5,
                     yaw_period_rad: float = 2 * np.pi) -> PalletMapError:
    """Match estimated pallets to true ones and report their errors (map frame).

    Pairs farther apart than ``match_radius_m`` are never matched: such a true pallet is
    ``missed`` and such an estimate ``spurious``. ``yaw_period_rad = pi`` treats a
    pallet turned by 180 degrees as correct.
    """
    truth_names = list(truth)
    est_names = list(estimated)
    matches: list[tuple[int, int]] = []
    if truth_names and est_names:
        distance = np.linalg.norm(_positions([truth[n] for n in truth_names])[:, None, :]
                                  - _positions([estimated[n] for n in est_names])[None, :, :],
                                  axis=2)
        rows, cols = linear_sum_assignment(np.where(distance <= match_radius_m, distance, 1e9))
        matches = [(int(r), int(c)) for r, c in zip(rows, cols, strict=True)
                   if distance[r, c] <= match_radius_m]
    pallets = []
    for row, col in matches:
        true_pose, est_pose = truth[truth_names[row]], estimated[est_names[col]]
        delta = est_pose.translation - true_pose.translation
        pallets.append(PalletError(
            truth_name=truth_names[row], estimate_name=est_names[col],
            position_error_m=float(np.linalg.norm(delta)),
            horizontal_error_m=float(np.linalg.norm(delta[:2])),
            yaw_error_rad=float(abs(wrap_angle(yaw_of(est_pose) - yaw_of(true_pose),
                                               yaw_period_rad)))))
    matched_truth = {truth_names[r] for r, _ in matches}
    matched_est = {est_names[c] for _, c in matches}
    position_errors = [p.position_error_m for p in pallets] or [float("nan")]
    yaw_errors = [p.yaw_error_rad for p in pallets] or [float("nan")]
    return PalletMapError(
        pallets=pallets, missed=[n for n in truth_names if n not in matched_truth],
        spurious=[n for n in est_names if n not in matched_est],
        mean_position_error_m=float(np.mean(position_errors)),
        max_position_error_m=float(np.max(position_errors)),
        max_yaw_error_rad=float(np.max(yaw_errors)))
