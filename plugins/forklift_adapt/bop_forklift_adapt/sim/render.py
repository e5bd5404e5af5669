"""A schematic top-view camera rendering of the yard (numpy RGB, uint8 (H, W, 3)).

World x runs to the right and y upward in the image. Ground storage locations are grey
bays, the truck bed slate blue with a dark cab, obstacles dark grey, pallets brown with
their three block rows drawn darker (the entry face is the side without a marker stripe;
a light stripe marks the back), the rear body yellow, the front body orange, the tines dark
grey; a carried pallet is drawn over the forks with a white outline, and a bar at the
top-left corner shows the lift height (full bar = 2.4 m).
"""

from __future__ import annotations

import math

import numpy as np

from bop_forklift_adapt.sim.planar import Planar, compose

GROUND = (214, 206, 186)
LOCATION = (165, 165, 165)
TRUCK_BED = (96, 112, 140)
TRUCK_CAB = (50, 58, 75)
OBSTACLE = (70, 70, 70)
PALLET = (150, 100, 50)
PALLET_BLOCK = (105, 68, 32)
PALLET_BACK = (225, 195, 150)
REAR_BODY = (240, 200, 30)
FRONT_BODY = (230, 140, 20)
TINE = (40, 40, 40)
OUTLINE = (255, 255, 255)


class TopViewCanvas:
    """A pixel grid over ``bounds`` (x_min, y_min, x_max, y_max) at ``resolution`` m/px."""

    def __init__(self, bounds: tuple[float, float, float, float], resolution: float):
        self.bounds = bounds
        self.resolution = resolution
        width = int(math.ceil((bounds[2] - bounds[0]) / resolution))
        height = int(math.ceil((bounds[3] - bounds[1]) / resolution))
        self.image = np.empty((height, width, 3), dtype=np.uint8)
        self.image[:] = GROUND
        cols = bounds[0] + (np.arange(width) + 0.5) * resolution
        rows = bounds[3] - (np.arange(height) + 0.5) * resolution
        self.x, self.y = np.meshgrid(cols, rows)

    def rectangle(self, centre: Planar, length: float, width: float,
                  colour: tuple[int, int, int], outline: tuple[int, int, int] | None = None
                  ) -> None:
        """Fill a rotated rectangle (m) centred at ``centre``; optionally outline it."""
        reach = math.hypot(length, width) / 2 + self.resolution
        x0, y0, x1, y1 = self.bounds
        c0 = max(0, int((centre[0] - reach - x0) / self.resolution))
        c1 = min(self.image.shape[1], int((centre[0] + reach - x0) / self.resolution) + 1)
        r0 = max(0, int((y1 - centre[1] - reach) / self.resolution))
        r1 = min(self.image.shape[0], int((y1 - centre[1] + reach) / self.resolution) + 1)
        if c0 >= c1 or r0 >= r1:
            return
        dx = self.x[r0:r1, c0:c1] - centre[0]
        dy = self.y[r0:r1, c0:c1] - centre[1]
        cos, sin = math.cos(centre[2]), math.sin(centre[2])
        u = cos * dx + sin * dy
        v = -sin * dx + cos * dy
        inside = (np.abs(u) <= length / 2) & (np.abs(v) <= width / 2)
        block = self.image[r0:r1, c0:c1]
        block[inside] = colour
        if outline is not None:
            edge = inside & ((np.abs(u) > length / 2 - self.resolution)
                             | (np.abs(v) > width / 2 - self.resolution))
            block[edge] = outline

    def pallet(self, pose: Planar, length: float, width: float, block_width: float,
               outline: tuple[int, int, int] | None = None) -> None:
        """A pallet whose frame (entry-face centre, x inward) is ``pose``."""
        centre = compose(pose, (length / 2, 0.0, 0.0))
        self.rectangle(centre, length, width, PALLET, outline)
        for offset in (-(width - block_width) / 2, 0.0, (width - block_width) / 2):
            self.rectangle(compose(centre, (0.0, offset, 0.0)), length, block_width,
                           PALLET_BLOCK)
        self.rectangle(compose(pose, (length - 0.05, 0.0, 0.0)), 0.1, width, PALLET_BACK)

    def lift_bar(self, lift: float, maximum: float) -> None:
        """A bar in the top-left corner whose length shows ``lift / maximum``."""
        length = int(round(np.clip(lift / maximum, 0.0, 1.0) * min(60, self.image.shape[1] - 4)))
        self.image[2:6, 2:2 + max(length, 1)] = TINE
