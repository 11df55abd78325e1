"""The reference curve of eq. 27 and the distance d of eq. 28, generalized to 3-D NED.

The paper flies in the x-z plane: the reference altitude s(x) rises from the measured altitude to
the target's as the vehicle moves forward by x - y_x, with length scale T_s. Here "forward" is the
horizontal line from the measured position y to the target r, and the distance d of a predicted
position from the curve counts the vertical offset, the lateral offset from that line and any
distance behind the start. In the paper's plane (east = 0) d is exactly eq. 28's |z - s(x)|.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from offboard.config import PlannerParams


@dataclass(frozen=True)
class Reference:
    """Eq. 27 frozen at one measurement.

    start_ned_m (3,): the measured position y_k. target_ned_m (3,): r. ts_m: T_s in use, m.
    direction (2,): horizontal unit vector from y to r (zero when r is straight above or below).
    """

    start_ned_m: np.ndarray
    target_ned_m: np.ndarray
    ts_m: float
    direction: np.ndarray

    @cached_property
    def _frame(self) -> np.ndarray:
        """(2, 2) rotation of horizontal offsets into [along; lateral] of the line to r."""
        c, s = self.direction
        return np.array([[c, s], [-s, c]])

    @classmethod
    def build(
        cls,
        start_ned_m: np.ndarray,
        target_ned_m: np.ndarray,
        ts_m: float,
        ts_max_fraction: float = np.inf,
        min_horizontal_m: float = 0.0,
    ) -> Reference:
        """Reference from y to r; T_s is capped at ts_max_fraction * horizontal distance.

        Closer than min_horizontal_m horizontally (a target straight above or below, or the last
        metre of the approach) the line to r has no useful direction and the reference is the
        target itself.
        """
        start = np.asarray(start_ned_m, dtype=float)
        target = np.asarray(target_ned_m, dtype=float)
        horiz = target[:2] - start[:2]
        dist = math.sqrt(float(horiz[0] * horiz[0] + horiz[1] * horiz[1]))
        direction = horiz / dist if dist > max(min_horizontal_m, 1e-6) else np.zeros(2)
        ts = min(ts_m, ts_max_fraction * dist) if np.isfinite(ts_max_fraction) else ts_m
        return cls(start, target, max(ts, 1e-6), direction)

    @classmethod
    def for_planner(
        cls, start_ned_m: np.ndarray, target_ned_m: np.ndarray, params: PlannerParams
    ) -> Reference:
        """The reference with the planner's T_s, its cap and its minimum horizontal leg."""
        return cls.build(
            start_ned_m,
            target_ned_m,
            params.reference_ts_m,
            params.reference_ts_max_fraction,
            params.reference_min_horizontal_m,
        )

    def points(self, n: int = 200) -> np.ndarray:
        """(n, 3) NED m on the curve, evenly spaced along the line from start to target."""
        y, r = self.start_ned_m, self.target_ned_m
        pts = y + np.linspace(0.0, 1.0, n)[:, None] * (r - y)
        if self.direction.any():
            progress = np.hypot(*(pts[:, :2] - y[:2]).T)
            pts[:, 2] = r[2] + (y[2] - r[2]) * np.exp(-progress / self.ts_m)
        return pts

    def distance(self, pos_ned_m: np.ndarray) -> np.ndarray:
        """d of eq. 28 for positions (M, 3) NED m -> (M,) m."""
        return self.distance_rows(pos_ned_m.T)

    def distance_rows(self, pos_rows: np.ndarray) -> np.ndarray:
        """d of eq. 28 for positions given as rows (3, M) [north, east, down] m -> (M,) m."""
        y = self.start_ned_m
        if not self.direction.any():
            # No horizontal leg (see build): the distance to the target point.
            r = self.target_ned_m
            dn = pos_rows[0] - r[0]
            de = pos_rows[1] - r[1]
            vert = pos_rows[2] - r[2]
            return np.sqrt(vert * vert + dn * dn + de * de)
        # [along; lateral] of the horizontal offset from y, in the frame of the line to r.
        al = self._frame @ (pos_rows[:2] - y[:2, None])
        behind = np.minimum(al[0], 0.0)
        # Eq. 27 at the progress along the line, clamped at the start, in NED:
        # s_d = r_d + (y_d - r_d) exp(-progress / T_s).
        rise = np.maximum(al[0], 0.0)
        rise *= -1.0 / self.ts_m
        np.exp(rise, out=rise)
        rise *= y[2] - self.target_ned_m[2]
        vert = pos_rows[2] - self.target_ned_m[2]
        vert -= rise
        vert *= vert
        al *= al
        vert += al[1]
        behind *= behind
        vert += behind
        return np.sqrt(vert, out=vert)
