"""Ground depth by Preston's law: a Gaussian pressure footprint stamped along the tool path.

Preston's law (design notes section 4): the removal depth rate is ``dh/dt = k_p p v_s`` with
the contact pressure ``p`` [Pa], the surface speed of the stone against the part ``v_s``
[m/s] and Preston's coefficient ``k_p`` [1/Pa] (``mu / u`` with the specific grinding energy
``u``: about 1e-11 /Pa for steel). The footprint of the stone is modelled as a round Gaussian
of standard deviation ``sigma_m`` that carries the normal force ``F``:

    p(x, y) = F / (2 pi sigma^2) exp(-((x - x_t)^2 + (y - y_t)^2) / (2 sigma^2))
    v_s     = 2 pi f_spindle r_stone          (the feed, mm/s, is negligible against m/s)

Each 1 ms sample ``k`` (tool contact point ``(x_k, y_k)``, force ``F_k``, spindle speed
``f_k``) adds ``k_p p_k(x, y) v_s,k dt`` to the depth map. Because the spindle slows under load
(``f`` falls almost linearly to stall), ``F v_s`` and with it the removal peaks near half the
stall force: pressing harder than that removes *less*.

A pass along a straight line at feed ``v`` with constant force removes, on its centre line,
``k_p F v_s / (sqrt(2 pi) sigma v)`` (tested): 45 um at 3 N, 200 Hz, 15 mm, 1 mm, 5 mm/s.

No rclpy, no ROS: arrays in, arrays out.
"""

import math
from dataclasses import asdict, dataclass, fields

import numpy as np

from grinding_force_estimator.errors import ConfigError, InputError


@dataclass(frozen=True)
class PrestonParams:
    """Preston coefficient ``k_p_per_pa`` [1/Pa], footprint ``sigma_m`` [m], stone radius
    ``stone_radius_m`` [m] (surface speed from the spindle speed) and the depth-map grid step
    ``resolution_m`` [m]."""

    k_p_per_pa: float = 1.0e-11
    sigma_m: float = 1.0e-3
    stone_radius_m: float = 0.015
    resolution_m: float = 0.2e-3

    def __post_init__(self):
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v <= 0:
                raise ConfigError(f'PrestonParams.{f.name}={v!r}: must be a finite number > 0')
        if self.resolution_m > self.sigma_m:
            raise ConfigError(f'PrestonParams.resolution_m={self.resolution_m!r} must be <= '
                              f'sigma_m={self.sigma_m!r} (the footprint would be aliased)')

    def to_dict(self):
        return asdict(self)


@dataclass
class DepthMap:
    """Removal depth ``depth_m`` ``[shape=(ny, nx)]`` [m] (positive = material removed) on the
    grid ``x_m`` ``[shape=(nx,)]``, ``y_m`` ``[shape=(ny,)]`` [m] (cell centres)."""

    x_m: np.ndarray
    y_m: np.ndarray
    depth_m: np.ndarray

    @property
    def extent_m(self):
        """(x0, x1, y0, y1) [m] of the cell edges, for ``imshow(extent=...)``."""
        dx = self.x_m[1] - self.x_m[0] if self.x_m.size > 1 else 0.0
        dy = self.y_m[1] - self.y_m[0] if self.y_m.size > 1 else 0.0
        return (self.x_m[0] - dx / 2, self.x_m[-1] + dx / 2,
                self.y_m[0] - dy / 2, self.y_m[-1] + dy / 2)

    def at(self, xy):
        """Bilinear depth [m] at points ``xy`` ``[shape=(n, 2)]`` [m] (clamped to the grid)."""
        xy = np.asarray(xy, dtype=float).reshape(-1, 2)
        fx = np.clip((xy[:, 0] - self.x_m[0]) / (self.x_m[1] - self.x_m[0]), 0,
                     self.x_m.size - 1.000001)
        fy = np.clip((xy[:, 1] - self.y_m[0]) / (self.y_m[1] - self.y_m[0]), 0,
                     self.y_m.size - 1.000001)
        i, j = fx.astype(int), fy.astype(int)
        ax, ay = fx - i, fy - j
        d = self.depth_m
        return ((1 - ay) * ((1 - ax) * d[j, i] + ax * d[j, i + 1])
                + ay * ((1 - ax) * d[j + 1, i] + ax * d[j + 1, i + 1]))


def surface_speed(spindle_hz, params=PrestonParams()):
    """Surface speed of the stone [m/s] for the spindle speed ``spindle_hz`` [Hz] (any shape)."""
    return 2.0 * math.pi * params.stone_radius_m * np.abs(np.asarray(spindle_hz, dtype=float))


def peak_removal_rate(force_n, spindle_hz, params=PrestonParams()):
    """Depth rate [m/s] at the footprint centre: ``k_p F / (2 pi sigma^2) v_s`` (any shape)."""
    f = np.clip(np.asarray(force_n, dtype=float), 0.0, None)
    return params.k_p_per_pa * f / (2.0 * math.pi * params.sigma_m ** 2) * \
        surface_speed(spindle_hz, params)


def grid_for(extent_m, params=PrestonParams(), margin_m=None):
    """Cell-centre grids ``(x_m, y_m)`` covering ``extent_m = (x0, x1, y0, y1)`` [m] plus
    ``margin_m`` (default 3 sigma) on every side, at ``params.resolution_m``."""
    x0, x1, y0, y1 = (float(v) for v in extent_m)
    if not all(math.isfinite(v) for v in (x0, x1, y0, y1)) or x1 < x0 or y1 < y0:
        raise InputError(f'extent_m={extent_m!r}: expected finite (x0, x1, y0, y1), x0 <= x1, '
                         'y0 <= y1 [m]')
    m = 3.0 * params.sigma_m if margin_m is None else float(margin_m)
    r = params.resolution_m
    x = np.arange(x0 - m, x1 + m + 0.5 * r, r)
    y = np.arange(y0 - m, y1 + m + 0.5 * r, r)
    return x, y


def depth_map(xy_m, force_n, spindle_hz, dt_s=1e-3, extent_m=None, params=PrestonParams(),
              chunk=4096):
    """Stamp the footprint of every sample; returns a :class:`DepthMap`.

    ``xy_m`` ``[shape=(n, 2)]`` [m] contact points; ``force_n`` ``[shape=(n,)]`` [N] normal force
    (the reference sensor; values <= 0 remove nothing); ``spindle_hz`` ``[shape=(n,)]`` [Hz];
    ``dt_s`` [s] sample period; ``extent_m`` (x0, x1, y0, y1) [m] of the map (default: the
    bounding box of the samples in contact), padded by 3 sigma.
    """
    xy = np.asarray(xy_m, dtype=float)
    f = np.asarray(force_n, dtype=float)
    hz = np.asarray(spindle_hz, dtype=float)
    n = f.shape[0] if f.ndim == 1 else -1
    if xy.shape != (n, 2) or f.shape != (n,) or hz.shape != (n,):
        raise InputError(f'depth_map: xy_m {xy.shape}, force_n {f.shape}, spindle_hz '
                         f'{hz.shape}: expected (n, 2), (n,), (n,)')
    for name, a in (('xy_m', xy), ('force_n', f), ('spindle_hz', hz)):
        if not np.all(np.isfinite(a)):
            raise InputError(f'depth_map: {name} has non-finite values')
    if not (math.isfinite(dt_s) and dt_s > 0):
        raise InputError(f'dt_s={dt_s!r}: must be a finite number > 0')
    on = f > 0.0
    if extent_m is None:
        if not on.any():
            raise InputError('depth_map: no sample in contact (force_n > 0) and no extent_m')
        p = xy[on]
        extent_m = (p[:, 0].min(), p[:, 0].max(), p[:, 1].min(), p[:, 1].max())
    x, y = grid_for(extent_m, params)
    depth = np.zeros((y.size, x.size))
    idx = np.flatnonzero(on)
    w = peak_removal_rate(f[idx], hz[idx], params) * dt_s      # centre depth per sample [m]
    s2 = 2.0 * params.sigma_m ** 2
    for a in range(0, idx.size, chunk):
        k = idx[a:a + chunk]
        gx = np.exp(-(x[None, :] - xy[k, 0:1]) ** 2 / s2)      # (c, nx)
        gy = np.exp(-(y[None, :] - xy[k, 1:2]) ** 2 / s2)      # (c, ny)
        depth += gy.T @ (w[a:a + chunk, None] * gx)
    return DepthMap(x_m=x, y_m=y, depth_m=depth)


def stroke_profile(dmap, strokes, spacing_m=0.2e-3, end_margin_m=0.0):
    """Depth [m] sampled every ``spacing_m`` along the strokes' centre lines, leaving out
    ``end_margin_m`` [m] at both ends of each stroke; returns ``(s_m, depth_m)`` (arc length
    along all strokes [m], depth [m]), both ``[shape=(k,)]``."""
    s_all, d_all = [], []
    base = 0.0
    for st in strokes:
        st = np.asarray(st, dtype=float)
        seg = np.linalg.norm(np.diff(st, axis=0), axis=1)
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        length = cum[-1]
        if length <= 2 * end_margin_m:
            base += length
            continue
        s = np.arange(end_margin_m, length - end_margin_m + 1e-12, spacing_m)
        pts = np.column_stack([np.interp(s, cum, st[:, 0]), np.interp(s, cum, st[:, 1])])
        s_all.append(base + s)
        d_all.append(dmap.at(pts))
        base += length
    if not s_all:
        return np.empty(0), np.empty(0)
    return np.concatenate(s_all), np.concatenate(d_all)


def depth_stats(dmap, strokes, end_margin_m=2e-3):
    """Depth statistics [um] along the strokes (``end_margin_m`` left out at each end: the
    touch-down and lift dwell marks): ``mean_um``, ``std_um``, ``min_um``, ``max_um``, plus
    ``map_max_um`` (deepest point of the whole map) and ``removed_mm3`` (removed volume)."""
    _, d = stroke_profile(dmap, strokes, end_margin_m=end_margin_m)
    cell = (dmap.x_m[1] - dmap.x_m[0]) * (dmap.y_m[1] - dmap.y_m[0])
    out = {'map_max_um': float(dmap.depth_m.max() * 1e6),
           'removed_mm3': float(dmap.depth_m.sum() * cell * 1e9)}
    if d.size == 0:
        out.update(mean_um=None, std_um=None, min_um=None, max_um=None)
    else:
        out.update(mean_um=float(d.mean() * 1e6), std_um=float(d.std() * 1e6),
                   min_um=float(d.min() * 1e6), max_um=float(d.max() * 1e6))
    return out
