"""A planned vehicle path: rear-axle poses with articulation and driving direction."""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, field_validator

from bop_core.errors import ControlError


class VehiclePath(BaseModel):
    """Samples along a path, about every ``spacing`` metres.

    ``poses`` (N, 3): rear-axle ``(x, y, theta)`` in the world (m, rad); ``gammas`` (N,):
    articulation (rad); ``directions`` (N,): +1 forks first, -1 reversing, the direction
    used to *arrive* at each sample (the first sample repeats the second's).
    """

    model_config = ConfigDict(frozen=True, arbitrary_types_allowed=True)
    poses: np.ndarray
    gammas: np.ndarray
    directions: np.ndarray

    @field_validator("poses")
    @classmethod
    def _poses_shape(cls, value: np.ndarray) -> np.ndarray:
        if value.ndim != 2 or value.shape[1] != 3 or len(value) < 1:
            raise ControlError(f"path poses must have shape (N, 3) with N >= 1, got "
                               f"{value.shape}")
        return value

    def length(self) -> float:
        """Total arc length (m)."""
        return float(np.linalg.norm(np.diff(self.poses[:, :2], axis=0), axis=1).sum())

    def segments(self) -> list[tuple[int, int, int]]:
        """``(first index, last index, direction)`` of the runs of one driving direction.

        Consecutive segments share their boundary sample (the cusp)."""
        if len(self.poses) < 2:
            return []
        runs = []
        start = 0
        for k in range(2, len(self.poses)):
            if self.directions[k] != self.directions[k - 1]:
                runs.append((start, k - 1, int(self.directions[k - 1])))
                start = k - 1
        runs.append((start, len(self.poses) - 1, int(self.directions[-1])))
        return runs

    def reversals(self) -> int:
        """How many times the driving direction changes."""
        return max(0, len(self.segments()) - 1)
