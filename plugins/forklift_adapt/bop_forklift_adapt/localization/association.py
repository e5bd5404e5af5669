"""Mahalanobis-distance data association of one frame of detections to mapped pallets.

Each detection is compared with each nearby mapped pallet by the squared Mahalanobis
distance ``d^2 = e^T S^-1 e`` of the 6-DoF innovation ``e`` (see
:mod:`bop_forklift_adapt.localization.mapper` for ``e`` and ``S``). A pair is admissible
when ``d^2`` is inside the chi-square gate; admissible pairs are assigned one-to-one
(two detections of one frame never share a pallet, so two nearby pallets stay apart) by
minimising the summed ``d^2`` (Hungarian method). A detection left over starts a new
pallet only when no mapped pallet is within ``min_new_separation_m`` (pallets cannot
overlap); otherwise it is rejected as a wrong association (an outlier, a displaced
pallet or a duplicate) and enters no factor.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.stats import chi2

from bop_forklift_adapt.localization.measurements import MeasurementError

Outcome = Literal["matched", "new", "rejected"]


@dataclass(frozen=True)
class AssociationDecision:
    """What happened to one detection of a frame.

    ``outcome`` is ``"matched"`` (``landmark`` is the mapped pallet it observes),
    ``"new"`` (it starts a pallet; ``landmark`` is filled in by the mapper) or
    ``"rejected"`` (``reason`` says why). ``distance_squared`` is the squared Mahalanobis
    distance to the chosen or nearest gated-out pallet (dimensionless), ``None`` when no
    pallet was a candidate.
    """

    detection_index: int
    outcome: Outcome
    landmark: str | None
    distance_squared: float | None
    reason: str


def chi_square_gate(probability: float, degrees_of_freedom: int = 6) -> float:
    """The squared-distance gate that a correct association passes with ``probability``."""
    if not 0.0 < probability < 1.0:
        raise MeasurementError(f"gate probability must lie in (0, 1), got {probability}")
    return float(chi2.ppf(probability, degrees_of_freedom))


def mahalanobis_squared(innovation: np.ndarray, covariance: np.ndarray) -> float:
    """``e^T S^-1 e`` for an innovation (n,) and a positive-definite covariance (n, n)."""
    e = np.asarray(innovation, dtype=float)
    s = np.asarray(covariance, dtype=float)
    try:
        factor = np.linalg.cholesky(s)
    except np.linalg.LinAlgError as exc:
        raise MeasurementError("innovation covariance is not positive definite; check the "
                               "detection and prior covariances") from exc
    whitened = np.linalg.solve(factor, e)
    return float(whitened @ whitened)


def associate_frame(distance_squared: np.ndarray, detection_positions: np.ndarray,
                    landmark_positions: np.ndarray, landmark_ids: list[str], gate: float,
                    min_new_separation_m: float) -> list[AssociationDecision]:
    """Assign the detections of one frame to mapped pallets, start new ones or reject them.

    ``distance_squared`` (D, L): squared Mahalanobis distances, ``inf`` where a pallet is
    not a candidate; ``detection_positions`` (D, 3) and ``landmark_positions`` (L, 3):
    positions in the ``map`` frame (metres); ``landmark_ids`` names the L pallets.
    Returns one decision per detection, in detection order.
    """
    d2 = np.asarray(distance_squared, dtype=float).reshape(len(detection_positions),
                                                           len(landmark_ids))
    det_xyz = np.asarray(detection_positions, dtype=float).reshape(-1, 3)
    lm_xyz = np.asarray(landmark_positions, dtype=float).reshape(-1, 3)
    count = len(det_xyz)
    decisions: list[AssociationDecision | None] = [None] * count
    admissible = d2 <= gate
    claimed: dict[int, int] = {}
    if count and len(landmark_ids) and admissible.any():
        big = 1e12
        rows, cols = linear_sum_assignment(np.where(admissible, d2, big))
        for row, col in zip(rows, cols, strict=True):
            if admissible[row, col]:
                claimed[int(col)] = int(row)
                decisions[row] = AssociationDecision(
                    int(row), "matched", landmark_ids[col], float(d2[row, col]),
                    f"d^2 {d2[row, col]:.2f} inside gate {gate:.2f}")
    started: list[np.ndarray] = []
    for row in range(count):
        if decisions[row] is not None:
            continue
        decisions[row] = _unassigned_decision(row, d2[row], admissible[row], det_xyz[row],
                                              lm_xyz, landmark_ids, claimed, started, gate,
                                              min_new_separation_m)
    return [d for d in decisions if d is not None]


def _unassigned_decision(row: int, d2_row: np.ndarray, admissible_row: np.ndarray,
                         position: np.ndarray, lm_xyz: np.ndarray, landmark_ids: list[str],
                         claimed: dict[int, int], started: list[np.ndarray], gate: float,
                         min_new_separation_m: float) -> AssociationDecision:
    """The decision for a detection the one-to-one assignment left without a pallet."""
    finite = np.isfinite(d2_row)
    nearest_d2 = float(np.min(d2_row[finite])) if finite.any() else None
    if admissible_row.any():
        col = int(np.argmin(np.where(admissible_row, d2_row, np.inf)))
        other = claimed.get(col)
        return AssociationDecision(
            row, "rejected", None, nearest_d2,
            f"pallet {landmark_ids[col]} is inside the gate but already observed by "
            f"detection {other} of this frame (duplicate detection)")
    separations = (np.linalg.norm(lm_xyz - position, axis=1) if len(lm_xyz)
                   else np.zeros(0))
    if len(separations) and float(np.min(separations)) < min_new_separation_m:
        col = int(np.argmin(separations))
        shown = f"d^2 {d2_row[col]:.2f}" if np.isfinite(d2_row[col]) else "d^2 not computed"
        return AssociationDecision(
            row, "rejected", None, nearest_d2,
            f"{separations[col]:.2f} m from pallet {landmark_ids[col]} ({shown} outside "
            f"gate {gate:.2f}); closer than {min_new_separation_m} m, so not a new pallet")
    for earlier in started:
        if float(np.linalg.norm(earlier - position)) < min_new_separation_m:
            return AssociationDecision(
                row, "rejected", None, nearest_d2,
                "overlaps another new pallet started in this frame (duplicate detection)")
    started.append(position)
    return AssociationDecision(row, "new", None, nearest_d2,
                               "no mapped pallet within the gate or the minimum separation")
