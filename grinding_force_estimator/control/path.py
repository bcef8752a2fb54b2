"""A point moving along a polyline at a constant speed: the controller's ``~/path`` input.

Pure numpy. :func:`grinding_force_estimator.demo.letter.sample_path` computes the same positions
vectorised (one per control period) for the demo's analysis.
"""

import math

import numpy as np

from grinding_force_estimator.errors import ConfigError, InputError


def as_points(points):
    """``points`` -> a float array ``[shape=(n, 3)]`` [m] (``n >= 0``, possibly not finite);
    :class:`InputError` if it is not n x 3 numbers."""
    try:
        return np.array(points, dtype=float).reshape(-1, 3)
    except (TypeError, ValueError):
        raise InputError(f'path points must be an (n, 3) array of numbers, got '
                         f'{points!r}') from None


class PathFollower:
    """Moves a point along a polyline at a constant speed.

    ``start`` (3,) [m], ``points`` ``[shape=(n, 3)]`` [m], ``speed`` [m/s] (finite, > 0);
    :meth:`advance` by ``dt`` [s] returns the new point; :attr:`done` once the last point is
    reached (at once for an empty path: the point stays at ``start``).
    """

    def __init__(self, start, points, speed):
        start = np.array(start, dtype=float)
        if start.shape != (3,) or not np.isfinite(start).all():
            raise InputError(f'path start must be 3 finite numbers, got {start.tolist()!r}')
        if isinstance(speed, bool) or not isinstance(speed, (int, float)) \
                or not math.isfinite(speed) or speed <= 0:
            raise ConfigError(f'path speed={speed!r}: must be a finite number > 0 [m/s]')
        pts = as_points(points)
        if not np.isfinite(pts).all():
            raise InputError(f'path points must be finite, got {pts.tolist()!r}')
        self.point = start
        self.points = list(pts)
        self.speed = float(speed)
        self.done = not self.points

    def advance(self, dt):
        """Move by ``speed * dt`` [m] along the path (``dt`` [s]); returns the point (3,) [m]."""
        step = self.speed * dt
        while self.points and step > 0:
            d = self.points[0] - self.point
            dist = float(np.linalg.norm(d))
            if dist <= step:
                self.point = self.points.pop(0).copy()
                step -= dist
            else:
                self.point = self.point + d * (step / dist)
                step = 0.0
        self.done = not self.points
        return self.point
