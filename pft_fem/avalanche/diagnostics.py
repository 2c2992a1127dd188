r"""Diagnostics of a solitary avalanche: positions, speeds, shape, stationarity.

Per output (:class:`WaveSnapshot`):

* ``mass`` :math:`\int h\,dx` and its drift from the initial mass;
* ``x_peak`` (maximum of ``h``), ``h_max``;
* ``x_front``: first point ahead of the peak where ``h`` falls to
  ``h_ahead + threshold`` (linear interpolation between columns), with
  ``h_ahead`` the median thickness 2 to 12 grains ahead of the steepest descent
  within half a domain ahead of the peak (the bed, or a deposit that the front
  meets on the periodic domain);
* ``x_tail``: first point behind the peak where the surface velocity falls
  below ``velocity_fraction`` of its maximum (the end of the moving layer);
* ``x_tail_thin``: first point behind the peak where ``h`` falls to within one
  grain of ``h_stop`` (Fig. 11's curve 2 removes the thin flowing tail behind
  it), but not behind ``x_tail``;
* ``width`` = front - tail, ``width_no_tail`` = front - tail_thin;
* ``deposit``: mean thickness over ``deposit_window`` grains behind the tail;
* ``excess_mass`` :math:`\int_{tail}^{front}(h - h_{bed})\,dx`;
* ``fluidized_fraction``
  :math:`\int_{wave}(h - z_{stat})\,dx / \int_{wave}h\,dx`;
* ``pieces``: the separate moving bodies (:func:`moving_pieces`): stretches of
  columns that stand above the bed by ``threshold`` and move faster than
  ``velocity_fraction`` of the largest surface velocity, apart by more than
  :data:`PIECE_GAP` grains of ground that does neither, each moving at least
  :data:`BODY_FRACTION` of the fastest; 1 for one wave, 2 or more once an avalanche
  has split.

Positions are unwrapped across the periodic boundary between outputs.
:class:`WaveTracker` keeps the time series, computes speeds, and decides when
the wave is stationary in its own frame: over the last ``window`` time units
the front speed (from the two half-windows) and ``h_max``, ``width`` and
``excess_mass`` change by less than ``tolerance`` (relative).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..params import Parameters, param

__all__ = ["WaveSnapshot", "WaveTracker", "WaveOptions", "column_profiles_of",
           "static_layer_where_moving", "RESTING_FRACTION", "SNAPSHOT_FIELDS",
           "stationary_status", "fate", "FATES", "excess_mass_jumps", "moving_pieces",
           "PIECE_GAP", "BODY_FRACTION"]

INF = math.inf


@dataclass(frozen=True)
class WaveOptions(Parameters):
    """How the wave is measured and when it counts as stationary (the ``[wave]``
    section of an avalanche case)."""

    threshold: float = param(0.1, 0.0, INF, low_open=True, high_open=True,
                             doc="front: h = h_ahead + threshold (grains)")
    velocity_fraction: float = param(0.01, 0.0, 1.0, low_open=True, high_open=True,
                                     doc="tail: surface velocity below this fraction of "
                                         "its maximum")
    deposit_window: float = param(10.0, 0.0, INF, low_open=True, high_open=True,
                                  doc="grains behind the tail averaged for the deposit")
    window: float = param(100.0, 0.0, INF, low_open=True, high_open=True,
                          doc="stationarity window (time)")
    tolerance: float = param(0.02, 0.0, INF, low_open=True, high_open=True,
                             doc="stationarity tolerance (relative), also of the fate: "
                                 "steady when the excess mass changes by less over the "
                                 "window")
    stop_when_stationary: bool = param(True, doc="stop the run once stationary")


@dataclass
class WaveSnapshot:
    t: float
    mass: float
    mass_drift: float
    h_max: float
    x_peak: float
    x_front: float
    x_tail: float
    x_tail_thin: float
    width: float
    width_no_tail: float
    deposit: float
    excess_mass: float
    fluidized_fraction: float
    surface_velocity_max: float
    front_speed: float = math.nan
    tail_speed: float = math.nan
    exists: bool = True
    frame_position: float = 0.0
    frame_speed: float = 0.0
    inflow: float = 0.0
    outflow: float = 0.0
    lapped: bool = False
    h_min: float = math.nan
    peak_speed: float = math.nan
    pieces: int = -1  # (-1: not counted, a row of a checkpoint written before it was)


SNAPSHOT_FIELDS = [f for f in WaveSnapshot.__dataclass_fields__]


def column_profiles_of(problem, state):
    """Per column: thickness, surface velocity, static-layer depth, flux."""
    h = state.h
    vx, J, delta, _ = problem.column_velocity(state.rho, h)
    vs = vx[:, -1]
    s = problem.ref.s_lev
    target = 0.1 * vs
    zst = np.full(len(h), np.nan)
    for c in np.nonzero(vs > 0)[0]:
        k = int(np.searchsorted(vx[c], target[c]))
        k = min(max(k, 1), len(s) - 1)
        v0, v1 = vx[c, k - 1], vx[c, k]
        frac = 0.0 if v1 == v0 else (target[c] - v0) / (v1 - v0)
        zst[c] = (s[k - 1] + frac * (s[k] - s[k - 1])) * h[c]
    return {"h": h, "surface_velocity": vs, "static_layer": zst, "flux": J, "delta": delta,
            "vx": vx}


#: a column rests (its static layer z_stat is not shown) where its surface velocity is at
#: most this fraction of the largest one
RESTING_FRACTION = 0.01


def static_layer_where_moving(z_stat, v_surface, fraction: float = RESTING_FRACTION):
    """``z_stat`` where the column moves (surface velocity above ``fraction`` of the
    largest), NaN where it rests: in a resting column the depth where v = 0.1 v_surface
    has no meaning.  The one rule of the plots and of the surface VTU."""
    z = np.array(z_stat, float)
    v = np.asarray(v_surface, float)
    top = float(np.nanmax(v)) if v.size and np.any(np.isfinite(v)) else 0.0
    z[~(v > fraction * max(top, 1e-300))] = np.nan
    return z


#: grains of resting or bare ground that separate two moving bodies (:func:`moving_pieces`)
PIECE_GAP = 10.0
#: a moving stretch is a body of its own when its fastest surface moves at least this
#: fraction of the fastest of all (a draining tail left behind is not an avalanche)
BODY_FRACTION = 0.2


def moving_pieces(x, h, vs, h_bed, threshold, v_min, L=None, gap=PIECE_GAP,
                  body=BODY_FRACTION) -> int:
    """The separate moving bodies over the columns at ``x``: runs of columns with
    ``h > h_bed + threshold`` and ``vs > v_min``, runs less than ``gap`` grains apart
    counted as one (``L``: periodic of that length, the last run joining the first
    across the boundary), and only runs whose fastest surface velocity is at least
    ``body`` times the largest of all."""
    h, vs, x = np.asarray(h), np.asarray(vs, float), np.asarray(x, float)
    idx = np.nonzero((h > h_bed + threshold) & (vs > v_min))[0]
    if idx.size == 0:
        return 0
    # a new run where the ground between two moving columns is wider than the gap
    cuts = np.nonzero(np.diff(x[idx]) > gap)[0] + 1
    runs = np.split(idx, cuts)
    if L is not None and len(runs) > 1 and (x[idx[0]] + L - x[idx[-1]]) <= gap:
        runs = [np.concatenate([runs[-1], runs[0]]), *runs[1:-1]]
    top = max(float(np.max(vs[r])) for r in runs)
    return int(sum(float(np.max(vs[r])) >= body * top for r in runs))


def _crossing_open(x, y, level, start, step):
    """Walk from column ``start`` in direction ``step`` until ``y`` drops to ``level``;
    the interpolated position, or the end of the domain if it never does."""
    i = start
    if y[i] <= level:
        return float(x[i])
    while 0 <= i + step < len(x):
        j = i + step
        if y[j] <= level:
            frac = 0.0 if y[i] == y[j] else min(max((y[i] - level) / (y[i] - y[j]), 0.0), 1.0)
            return float(x[i] + frac * (x[j] - x[i]))
        i = j
    return float(x[i])


def _crossing(x, y, level, start, step, L, ncol):
    """Walk from column ``start`` in direction ``step`` (periodic) until ``y``
    drops to ``level``; return the interpolated position (not wrapped)."""
    i = start
    pos = x[start]
    if y[start] <= level:
        return pos, 0
    for n in range(ncol):
        j = (i + step) % ncol
        if y[j] <= level:
            yi, yj = y[i], y[j]
            frac = 0.0 if yi == yj else min(max((yi - level) / (yi - yj), 0.0), 1.0)
            dx = (x[j] - x[i]) % L if step > 0 else -((x[i] - x[j]) % L)
            return pos + frac * dx, n
        dx = (x[j] - x[i]) % L if step > 0 else -((x[i] - x[j]) % L)
        pos += dx
        i = j
    return pos, ncol


class WaveTracker:
    """Accumulates :class:`WaveSnapshot` objects of a run."""

    def __init__(self, problem, h_bed, h_stop, options: WaveOptions | None = None, mass0=None,
                 **overrides):
        self.problem = problem
        self.L = problem.ref.L
        self.h_bed = float(h_bed)
        self.h_stop = float(h_stop)
        o = options or WaveOptions()
        self.options = o = o.replace(**overrides) if overrides else o
        self.threshold = o.threshold
        self.velocity_fraction = o.velocity_fraction
        self.deposit_window = o.deposit_window
        self.window = o.window
        self.tolerance = o.tolerance
        self.mass0 = mass0
        self.snapshots: list[WaveSnapshot] = []
        self._unwrap = {}

    def _unwrapped(self, key, x):
        prev = self._unwrap.get(key)
        if prev is None or not math.isfinite(prev):
            self._unwrap[key] = x
            return x
        d = (x - prev + 0.5 * self.L) % self.L - 0.5 * self.L
        self._unwrap[key] = prev + d
        return prev + d

    def _front_tail(self, x, h, vs, ip, vmax):
        """Front, tail and thin-tail positions in the domain's coordinate (periodic:
        not wrapped), and the thickness of the layer ahead of the front."""
        n, L = len(x), self.L
        v_tail = self.velocity_fraction * vmax  # the tail: interpolated between columns
        if not self.problem.ref.periodic:
            h_ahead = self.h_bed
            xf = _crossing_open(x, h, h_ahead + self.threshold, ip, +1)
            xt = _crossing_open(x, vs, v_tail, ip, -1)
            xt2 = max(_crossing_open(x, h, self.h_stop + 1.0, ip, -1), xt)
            return xf, xt, xt2
        # the front: the steepest descent within half a domain ahead of the peak; the
        # layer ahead is the median thickness 2 to 12 grains beyond it (the bed, or a
        # deposit that the front meets on the periodic domain)
        fwd = np.nonzero(((x - x[ip]) % L) <= 0.5 * L)[0]
        fwd = fwd[np.argsort((x[fwd] - x[ip]) % L)]
        drops = h[fwd] - h[(fwd + 1) % n]
        i_s = int(fwd[int(np.argmax(drops))])
        dist = (x - x[i_s]) % L
        sel = (dist >= 2.0) & (dist <= 12.0)
        h_ahead = float(np.median(h[sel])) if np.any(sel) else self.h_bed
        xf, _ = _crossing(x, h, h_ahead + self.threshold, ip, +1, L, n)
        xt, _ = _crossing(x, vs, v_tail, ip, -1, L, n)
        xt = max(xt, xf - L)  # the moving layer is at most the whole domain
        xt2, _ = _crossing(x, h, self.h_stop + 1.0, ip, -1, L, n)
        return xf, xt, max(xt2, xt)

    def _wave_integrals(self, x, h, zst, ip, xf, xt):
        """Deposit behind the tail, excess mass and fluidized fraction of the wave."""
        w = self.problem.ref.column_weights()
        if self.problem.ref.periodic:
            behind = (x[ip] - x) % self.L
            ahead = (x - x[ip] + 0.5 * self.L) % self.L - 0.5 * self.L  # signed, from peak
        else:
            behind, ahead = x[ip] - x, x - x[ip]
        tail_d = x[ip] - xt
        sel = (behind > tail_d) & (behind <= tail_d + self.deposit_window)
        deposit = float(np.mean(h[sel])) if np.any(sel) else math.nan
        wave = (ahead >= xt - x[ip]) & (ahead <= xf - x[ip])
        excess = float(np.sum((h[wave] - self.h_bed) * w[wave]))
        fl = np.nan_to_num(h[wave] - zst[wave], nan=0.0)
        frac = (float(np.sum(np.maximum(fl, 0.0) * w[wave]) / np.sum(h[wave] * w[wave]))
                if np.any(wave) else 0.0)
        return deposit, excess, frac

    def observe(self, state, cols=None, frame=None) -> WaveSnapshot:
        """Measure ``state``; ``frame``: ``(X, c, budget, inflow, outflow)`` of a run in a
        moving frame or on an open domain (positions are then reported in the lab)."""
        p = self.problem
        cols = cols or column_profiles_of(p, state)
        x = p.ref.x_col
        h, vs, zst = cols["h"], cols["surface_velocity"], cols["static_layer"]
        X, c, budget, inflow, outflow = frame if frame is not None else (0.0, 0.0, None, 0.0,
                                                                         0.0)
        mass = p.mass(h)
        if self.mass0 is None:
            self.mass0 = mass
        drift = (mass - (self.mass0 if budget is None else budget)) / self.mass0
        ip = int(np.argmax(h))
        vmax = float(np.max(vs))
        extra = {"frame_position": X, "frame_speed": c, "inflow": inflow, "outflow": outflow,
                 "h_min": float(np.min(h))}
        if not (h[ip] > self.h_bed + self.threshold and vmax > 1e-8):
            nan = math.nan
            xp = (self._unwrapped("peak", float(x[ip])) if p.ref.periodic
                  else float(x[ip]) + X)
            snap = WaveSnapshot(state.t, mass, drift, float(h[ip]), xp, nan, nan,
                                nan, nan, nan, nan, 0.0, 0.0, vmax, exists=False, pieces=0,
                                **extra)
            self._speeds(snap)
            self.snapshots.append(snap)
            return snap
        xf, xt, xt2 = self._front_tail(x, h, vs, ip, vmax)
        deposit, excess, frac = self._wave_integrals(x, h, zst, ip, xf, xt)
        if p.ref.periodic:
            xf_u = self._unwrapped("front", xf % self.L)
            xt_u = self._unwrapped("tail", xt % self.L)
            xp_u = self._unwrapped("peak", float(x[ip]))
        else:
            xf_u, xt_u, xp_u = xf + X, xt + X, float(x[ip]) + X
        snap = WaveSnapshot(state.t, mass, drift, float(h[ip]), xp_u, xf_u, xt_u,
                            xt_u + (xt2 - xt), xf - xt, xf - xt2, deposit, excess, frac, vmax,
                            **extra)
        snap.lapped = self._lapped(snap)
        snap.pieces = moving_pieces(x, h, vs, self.h_bed, self.threshold,
                                    self.velocity_fraction * vmax,
                                    L=self.L if p.ref.periodic else None)
        self._speeds(snap)
        self.snapshots.append(snap)
        return snap

    def _speeds(self, snap):
        if self.snapshots:
            last = self.snapshots[-1]
            dt = snap.t - last.t
            if dt > 0 and last.exists:
                snap.front_speed = (snap.x_front - last.x_front) / dt
                snap.tail_speed = (snap.x_tail - last.x_tail) / dt
            if dt > 0:
                snap.peak_speed = (snap.x_peak - last.x_peak) / dt

    def _lapped(self, snap) -> bool:
        """Periodic domain: the front has reached ground the wave already passed over
        (its first tail position plus one lap)."""
        if not self.problem.ref.periodic:
            return False
        first = next((s for s in self.snapshots if s.exists), snap)
        return bool(snap.x_front >= first.x_tail + self.L)

    # -- time-series analysis ---------------------------------------------------
    def series(self, name):
        return np.array([getattr(s, name) for s in self.snapshots], dtype=float)

    def _window(self):
        t = self.series("t")
        if len(t) < 6 or t[-1] - t[0] < self.window:
            return None
        sel = t >= t[-1] - self.window
        return sel if np.count_nonzero(sel) >= 6 else None

    def rates(self) -> dict:
        """Linear-fit rates over the last window: speed, its change, and the
        rates of change of h_max, width, excess mass, deposit."""
        t = self.series("t")
        sel = t >= t[-1] - self.window if len(t) else t
        out = {}
        if len(t) < 4 or np.count_nonzero(sel) < 4 or not self.snapshots[-1].exists:
            return out
        tw = t[sel]
        xf = self.series("x_front")[sel]
        if np.all(np.isfinite(xf)):
            c2 = np.polyfit(tw - tw[-1], xf, 2)
            out["front_speed"] = float(c2[1])
            out["front_acceleration"] = float(2 * c2[0])
        xt = self.series("x_tail")[sel]
        if np.all(np.isfinite(xt)):
            out["tail_speed"] = float(np.polyfit(tw, xt, 1)[0])
        for name in ("h_max", "width", "width_no_tail", "excess_mass", "deposit"):
            y = self.series(name)[sel]
            if np.all(np.isfinite(y)):
                out[f"d{name}_dt"] = float(np.polyfit(tw, y, 1)[0])
        return out

    def stationary(self) -> bool:
        """Speed and shape steady over the last window (relative ``tolerance``)."""
        sel = self._window()
        if sel is None or not all(s.exists for s in np.array(self.snapshots)[sel]):
            return False
        t = self.series("t")[sel]
        xf = self.series("x_front")[sel]
        half = t >= t[0] + 0.5 * (t[-1] - t[0])
        if np.count_nonzero(half) < 3 or np.count_nonzero(~half) < 3:
            return False
        c1 = np.polyfit(t[~half], xf[~half], 1)[0]
        c2 = np.polyfit(t[half], xf[half], 1)[0]
        if not (abs(c2) > 1e-6 and abs(c2 - c1) <= self.tolerance * abs(c2)):
            return False
        span = t[-1] - t[0]
        for name in ("h_max", "width", "excess_mass"):
            y = self.series(name)[sel]
            rate = np.polyfit(t, y, 1)[0]
            scale = max(abs(float(np.mean(y))), 1e-12)
            if abs(rate) * span > self.tolerance * scale:
                return False
        return True

    def stationarity_report(self) -> str:
        """The measures of :meth:`stationary` in words, for the run's log: the relative
        change of the front speed between the half-windows and the relative drifts of
        ``h_max``, ``width``, ``excess_mass`` over the window, against the tolerance."""
        t = self.series("t")
        if not self.snapshots or not self.snapshots[-1].exists:
            return "no wave"
        sel = self._window()
        if sel is None and t[-1] - t[0] < self.window:
            return (f"not decided: the run covers {t[-1] - t[0]:.4g} of the {self.window:g} "
                    "time units of the window")
        if sel is None:
            n = int(np.count_nonzero(t >= t[-1] - self.window))
            return (f"not decided: {n} outputs in the window, 6 needed (a shorter [output] "
                    "interval or a longer [wave] window)")
        if not all(s.exists for s in np.array(self.snapshots)[sel]):
            return "not decided: the wave did not exist throughout the window"
        tw, xf = t[sel], self.series("x_front")[sel]
        half = tw >= tw[0] + 0.5 * (tw[-1] - tw[0])
        if np.count_nonzero(half) < 3 or np.count_nonzero(~half) < 3:
            return "not decided: too few outputs in the window"
        c1 = np.polyfit(tw[~half], xf[~half], 1)[0]
        c2 = np.polyfit(tw[half], xf[half], 1)[0]
        parts = [f"speed {c2:.4g}, change {abs(c2 - c1) / max(abs(c2), 1e-12):.2%}"]
        for name in ("h_max", "width", "excess_mass"):
            y = self.series(name)[sel]
            drift = abs(np.polyfit(tw, y, 1)[0]) * (tw[-1] - tw[0])
            parts.append(f"{name} {drift / max(abs(float(np.mean(y))), 1e-12):.2%}")
        verdict = "stationary" if self.stationary() else "not stationary"
        return (f"{verdict} over the last {self.window:g} time units ({', '.join(parts)}; "
                f"tolerance {self.tolerance:.2%})")

    def rows(self, start: int = 0):
        """The snapshots from ``start`` on as dictionaries (field: value; the fields
        are numbers and flags, so a shallow copy is a copy)."""
        return [{k: getattr(s, k) for k in SNAPSHOT_FIELDS} for s in self.snapshots[start:]]

    def state_dict(self):
        return {"rows": self.rows(), "unwrap": dict(self._unwrap), "mass0": self.mass0}

    def load_state(self, d):
        self.snapshots = [WaveSnapshot(**r) for r in d["rows"]]
        self._unwrap = dict(d["unwrap"])
        self.mass0 = d["mass0"]


FATES = ("arrested", "decays", "steady", "grows", "whole layer flows", "undecided")
# a layer whose surface moves slower than this (sqrt(g d)) is arrested; the slowest
# uniform flows computed (1.001 h_stop, mu0 = 2) move at about 0.05
ARREST_VELOCITY = 1e-3


def excess_mass_jumps(m) -> bool:
    """Whether a series of excess masses has a step larger than 5 % of its mean and
    than 4 times its median step (see :func:`fate`)."""
    steps = np.abs(np.diff(np.asarray(m, float)))
    if steps.size < 2:
        return False
    big = float(np.max(steps))
    return big > 0.05 * float(np.mean(m)) and big > 4.0 * float(np.median(steps))


def fate(tracker: WaveTracker, window: float, tolerance: float | None = None,
         rear_margin=2.0):
    """What became of the wave: ``(fate, rate, decay_time)``.

    One of :data:`FATES`, from the last ``window`` time units: *arrested* when no
    moving layer is left (no bump above the bed and the surface slower than
    :data:`ARREST_VELOCITY`); *whole layer flows* when the whole layer moves without a
    bump above the bed (uniform flow on the periodic domain; on an open bed such a
    moving remnant below the threshold *decays*: it is what is left of the wave), when
    the moving layer reaches the rear of an open domain (within ``rear_margin`` grains)
    or spans a periodic one; else from the relative trend of the excess mass over the
    window, ``rate`` (least-squares slope over the mean): *decays* / *grows* when
    ``|rate| window > tolerance``, else *steady*; ``tolerance`` defaults to the
    tracker's (``[wave] tolerance``).  *undecided* with fewer than three outputs in the
    window, or when the excess-mass series jumps within the window (a step between
    outputs larger than 5 % of its mean and than 4 times its median step): the
    wave's extent changed, not its mass (the end of the moving layer, ``x_tail``,
    moving by hundreds of grains when a long creeping tail crosses the velocity
    fraction, as on beds thinner than h_stop), so the trend says nothing about the
    wave.  ``decay_time`` is ``1 / |rate|`` when the wave decays."""
    if tolerance is None:
        tolerance = tracker.tolerance
    last = tracker.snapshots[-1]
    ref = tracker.problem.ref
    if not last.exists:  # no bump above the bed: arrested, or a layer flowing uniformly
        if last.surface_velocity_max < ARREST_VELOCITY:
            return "arrested", math.nan, math.nan
        if not ref.periodic:  # a remnant below the threshold that still moves on the
            return "decays", math.nan, math.nan  # open bed: the wave has decayed into it
        return "whole layer flows", math.nan, math.nan
    if ref.periodic:
        spans = last.width >= 0.95 * tracker.L
    else:
        spans = last.x_tail - last.frame_position <= float(ref.x_col[0]) + rear_margin
    if spans:
        return "whole layer flows", math.nan, math.nan
    t = tracker.series("t")
    sel = t >= t[-1] - window
    m = tracker.series("excess_mass")[sel]
    if np.count_nonzero(sel) < 3 or not np.all(np.isfinite(m)) or np.mean(m) <= 0:
        return "undecided", math.nan, math.nan  # too few outputs to see a trend
    if excess_mass_jumps(m):
        return "undecided", math.nan, math.nan
    rate = float(np.polyfit(t[sel], m, 1)[0] / np.mean(m))
    if rate * window < -tolerance:
        return "decays", rate, 1.0 / abs(rate)
    if rate * window > tolerance:
        return "grows", rate, math.nan
    return "steady", rate, math.nan


def stationary_status(snap: WaveSnapshot, L: float, h_bed: float, threshold: float) -> str:
    """What a wave found stationary in its own frame is.

    * moving layer as long as the domain: a uniformly flowing layer;
    * deposit behind the tail differing from the bed by more than ``threshold``:
      steady only because, on the periodic domain, the front runs on the deposit
      that the tail left a lap before (on an unbounded bed its excess mass would
      change at ``-v_tail (deposit - bed)``);
    * otherwise a stationary solitary wave on the bed.
    """
    if not math.isfinite(snap.width) or snap.width >= 0.95 * L:
        return "stationary: the whole layer flows (no solitary wave)"
    if math.isfinite(snap.deposit) and abs(snap.deposit - h_bed) > threshold:
        return (f"stationary on its own deposit (deposit - bed = {snap.deposit - h_bed:+.3g}): "
                "a wave of the periodic domain, not a solitary wave on the bed")
    return "stationary solitary wave"
