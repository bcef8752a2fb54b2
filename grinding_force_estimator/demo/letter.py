"""The letter "A" as grinding strokes, and the tool path that traces it (pure numpy, no rclpy).

A letter is a list of strokes; a stroke is a polyline in the table plane, ``[shape=(n, 2)]``
[m], ground in contact. :func:`tool_path` joins the strokes into one 3-D path for the
impedance controller's ``~/path`` input: it starts above the first stroke at ``lift_m``,
descends to the surface, grinds the stroke, lifts, travels in the air to the next stroke,
descends, and so on, ending lifted. :func:`sample_path` replays the path at a constant speed
exactly like the controller node's ``PathFollower`` (position command per control period), and
:class:`ToolPath` records which path segments are strokes, so that the contact phases of a
run can be known from the command timing, not guessed from the force.

Coordinates: x, y in the table plane [m]; z up [m], the surface at ``surface_z_m``.
"""

import math
from dataclasses import dataclass

import numpy as np

from grinding_force_estimator.control.impedance import CONTROL_PERIOD_S
from grinding_force_estimator.errors import ConfigError


def _positive(name, value, upper=None):
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or value <= 0:
        raise ConfigError(f'{name}={value!r}: must be a finite number > 0')
    if upper is not None and value > upper:
        raise ConfigError(f'{name}={value!r}: must be <= {upper}')
    return float(value)


def letter_a(height_m=0.03, width_m=0.02, crossbar_frac=0.4, origin_m=(0.0, 0.0)):
    """The strokes of a capital "A": left leg up, right leg down, crossbar left to right.

    ``height_m`` [m] apex above the baseline; ``width_m`` [m] between the feet;
    ``crossbar_frac`` [-] height of the crossbar as a fraction of ``height_m`` (0..1 exclusive);
    ``origin_m`` (2,) [m]: the left foot. Returns a list of 3 arrays ``[shape=(2, 2)]`` [m]
    (start and end point of each stroke).
    """
    h = _positive('height_m', height_m, 0.2)
    w = _positive('width_m', width_m, 0.2)
    c = _positive('crossbar_frac', crossbar_frac)
    if c >= 1.0:
        raise ConfigError(f'crossbar_frac={crossbar_frac!r}: must be in (0, 1)')
    o = np.asarray(origin_m, dtype=float)
    if o.shape != (2,) or not np.all(np.isfinite(o)):
        raise ConfigError(f'origin_m={origin_m!r}: must be 2 finite numbers [m]')
    left, apex, right = o + (0.0, 0.0), o + (0.5 * w, h), o + (w, 0.0)
    yc = c * h
    bar_l = o + (0.5 * w * c, yc)
    bar_r = o + (w - 0.5 * w * c, yc)
    return [np.array([left, apex]), np.array([apex, right]), np.array([bar_l, bar_r])]


@dataclass
class ToolPath:
    """A 3-D tool path: ``points`` ``[shape=(n, 3)]`` [m] and per segment ``grind``
    ``[shape=(n - 1,)]`` bool (True: a stroke on the surface, False: descent, lift or travel
    in the air). ``strokes`` the letter's strokes it was built from (list of (k, 2) [m])."""

    points: np.ndarray
    grind: np.ndarray
    strokes: list

    def segment_lengths(self):
        """Length of each segment [m] ``[shape=(n - 1,)]``."""
        return np.linalg.norm(np.diff(self.points, axis=0), axis=1)

    def length_m(self):
        """Total path length [m]."""
        return float(self.segment_lengths().sum())

    def grind_length_m(self):
        """Length ground in contact (the strokes) [m]."""
        return float(self.segment_lengths()[self.grind].sum())

    def stroke_runs(self):
        """The strokes as runs of grinding segments: ``[(first, last), ...]`` segment indices
        (inclusive), in path order."""
        runs, k, n = [], 0, self.grind.size
        while k < n:
            if self.grind[k]:
                j = k
                while j + 1 < n and self.grind[j + 1]:
                    j += 1
                runs.append((k, j))
                k = j + 1
            else:
                k += 1
        return runs

    def stroke_windows_s(self, speed_m_per_s, start_offset_m=0.0):
        """Time windows ``[(t0, t1), ...]`` [s] of the strokes (runs of grinding segments),
        measured from the moment the follower leaves its start point, when it first has to
        travel ``start_offset_m`` [m] from its start to ``points[0]``."""
        v = _positive('speed_m_per_s', speed_m_per_s, 1.0)
        s = np.concatenate([[0.0], np.cumsum(self.segment_lengths())]) + start_offset_m
        return [(s[k] / v, s[j + 1] / v) for k, j in self.stroke_runs()]

    def stroke_lengths_m(self):
        """Length of each stroke (run of grinding segments) [m], in path order."""
        ln = self.segment_lengths()
        return [float(ln[k:j + 1].sum()) for k, j in self.stroke_runs()]

    def stroke_progress(self, xy):
        """Where measured carrier positions are along the strokes, by the carrier itself, not
        by the clock: a follower that pauses (held steps) or loses time (state gaps) is
        tracked where it is.

        ``xy`` ``[shape=(n, 2)]`` [m]: the carrier's table-plane positions in time order, from
        the start of the path. The path's segments in the table plane (descents and lifts are
        vertical, so they drop out) are followed in order: a sample belongs to the current
        segment until it is at least as close to the next one. Returns ``(stroke, along_m)``,
        both ``[shape=(n,)]``: the index of the stroke being ground (-1 on a travel segment)
        and the distance along it [m] (NaN on travel).
        """
        p = np.asarray(xy, dtype=float)
        if p.ndim != 2 or p.shape[1] != 2:
            raise ConfigError(f'xy has shape {p.shape}: expected (n, 2) [m]')
        # per segment: its stroke (-1: not a stroke) and the stroke length before it [m]
        seg_stroke = np.full(self.grind.size, -1)
        seg_before = np.zeros(self.grind.size)
        ln = self.segment_lengths()
        for i, (first, last) in enumerate(self.stroke_runs()):
            seg_stroke[first:last + 1] = i
            seg_before[first:last + 1] = np.concatenate([[0.0], np.cumsum(ln[first:last])])
        a, b = self.points[:-1, :2], self.points[1:, :2]
        d = b - a
        ln2 = np.einsum('ij,ij->i', d, d)
        keep = ln2 > 1e-18                   # drop the vertical moves
        a, d, ln2 = a[keep], d[keep], ln2[keep]
        seg_stroke, seg_before = seg_stroke[keep], seg_before[keep]
        stroke = np.full(p.shape[0], -1)
        along = np.full(p.shape[0], np.nan)
        if ln2.size == 0:
            return stroke, along

        def project(i, q):
            u = min(1.0, max(0.0, float((q - a[i]) @ d[i]) / ln2[i]))
            e = q - (a[i] + u * d[i])
            return float(e @ e), u

        j = 0
        for n, q in enumerate(p):
            dist, u = project(j, q)
            while j + 1 < ln2.size:
                dist_next, u_next = project(j + 1, q)
                if dist_next > dist:
                    break
                j, dist, u = j + 1, dist_next, u_next
            if seg_stroke[j] >= 0:
                stroke[n] = seg_stroke[j]
                along[n] = seg_before[j] + u * math.sqrt(ln2[j])
        return stroke, along


def tool_path(strokes, lift_m=0.005, surface_z_m=0.0):
    """Join ``strokes`` (list of ``[shape=(k, 2)]`` [m]) into a :class:`ToolPath`.

    ``lift_m`` [m] above ``surface_z_m`` for the air moves (descents and lifts are vertical,
    travel is straight at the lift height). The path starts above the first stroke's start.
    """
    lift = _positive('lift_m', lift_m, 0.1)
    if not strokes:
        raise ConfigError('strokes is empty: nothing to grind')
    z0 = float(surface_z_m)
    zl = z0 + lift
    pts, grind = [], []
    for i, st in enumerate(strokes):
        st = np.asarray(st, dtype=float)
        if st.ndim != 2 or st.shape[1] != 2 or st.shape[0] < 2 or not np.all(np.isfinite(st)):
            raise ConfigError(f'stroke {i} has shape {st.shape}: expected finite (k >= 2, 2) '
                              '[m]')
        if pts:
            grind.append(False)          # travel at the lift height (zero length if none)
        pts.append([st[0, 0], st[0, 1], zl])
        pts.append([st[0, 0], st[0, 1], z0])
        grind.append(False)              # descent
        for p in st[1:]:
            pts.append([p[0], p[1], z0])
            grind.append(True)           # the stroke, in contact
        pts.append([st[-1, 0], st[-1, 1], zl])
        grind.append(False)              # lift
    points = np.array(pts)
    grind = np.array(grind, dtype=bool)
    return ToolPath(points=points, grind=grind, strokes=[np.asarray(s, float) for s in strokes])


def sample_path(start, points, speed_m_per_s, period_s=CONTROL_PERIOD_S, n=None):
    """Position commands of a constant-speed follower, one per ``period_s`` [s].

    Same arithmetic as the controller node's ``PathFollower``: from ``start`` (3,) [m] along
    ``points`` ``[shape=(m, 3)]`` [m] at ``speed_m_per_s`` [m/s]; the k-th output is the point
    after ``k + 1`` periods. ``n``: number of outputs (default: until the end, plus one).
    Returns ``[shape=(n, 3)]`` [m].
    """
    v = _positive('speed_m_per_s', speed_m_per_s, 1.0)
    pts = np.vstack([np.asarray(start, dtype=float)[None], np.asarray(points, dtype=float)])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    if n is None:
        n = int(math.ceil(cum[-1] / (v * period_s))) + 1
    s = np.minimum((np.arange(n) + 1) * v * period_s, cum[-1])
    out = np.empty((n, 3))
    for d in range(3):
        out[:, d] = np.interp(s, cum, pts[:, d])
    return out
