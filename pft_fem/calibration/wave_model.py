r"""The model of a calibration's wave tables: the solitary wave of a material at a
given slope and excess mass (or bed), its measures, and their derivatives with respect
to the material.

:class:`WaveModel` keeps one converged wave per (slope, excess mass) on a fixed open
mesh (:class:`WaveMesh`) and moves it to a new material by a homotopy: all
parameters are interpolated linearly from the last converged wave's to the new
ones, with Newton (:meth:`~pft_fem.travelling.wave.TravellingWaveProblem.solve`,
bed thickness free at the prescribed excess mass) at each stage, the step halved on
failure and doubled on success, a secant predictor between stages.  Close to the
last wave (the next evaluation of a least-squares fit) this is one Newton solve.

The derivatives of the measures (speed, bed thickness over ``h_stop``, height,
widths, static layer under the peak) follow from the implicit function theorem at
the converged wave: :math:`\partial x/\partial p = -R_x^{-1} R_p`, with the bordered
Jacobian :math:`R_x` factorized once and :math:`R_p` a central difference of the
residual at fixed unknowns; each measure is then differenced along
:math:`(\partial x/\partial p, 1)`.  No wave is re-solved to differentiate, so the
derivatives are those of the discrete wave to round-off (the test compares them
with re-solved waves at perturbed parameters).

No wave (the homotopy fails, the wave converges to the uniform bed, or its tail
reaches the outflow so that its measures are those of the domain) is reported as
``None``: the calibration turns it into a finite penalty.

The mesh is a :class:`WaveMesh`, its fields declared with
:func:`~pft_fem.params.param` (the ``[wave_model]`` section of a calibrate case is
derived from it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..avalanche.mesh import front_graded_vertices, structured_mesh
from ..avalanche.problem import SURFACE_CONDITION, SURFACE_CONDITIONS, AvalancheProblem
from ..nonlinear import ConvergenceError
from ..params import INF, Material, ParameterError, Parameters, Scales, param
from ..travelling.wave import TravellingWaveProblem, place_on, vanishes
from ..travelling.wavefile import load_wave
from .data import WAVE_CONDITIONS, WAVE_TARGETS

__all__ = ["WAVE_TARGETS", "WAVE_CONDITIONS", "WaveMesh", "WaveModel", "h_stop_of"]

_MATERIAL = tuple(Material.specs())
_SCALES = tuple(Scales.specs())


@dataclass(frozen=True)
class WaveMesh(Parameters):
    """The open mesh of the wave evaluations: length ``L``, ``Nz`` levels, columns of
    ``dx_front`` around the front (``front_behind`` behind, ``front_ahead`` ahead of
    it) growing by ``growth`` up to ``dx_far``; the front held ``ahead`` grains from
    the inflow; the paper's surface condition by default."""

    L: float = param(3000.0, 0.0, INF, low_open=True, high_open=True,
                     doc="domain length (grains)")
    Nz: int = param(12, 1, 400, doc="levels in depth")
    dx_front: float = param(1.0, 0.0, INF, low_open=True, high_open=True,
                            doc="columns at the front")
    dx_far: float = param(8.0, 0.0, INF, low_open=True, high_open=True,
                          doc="columns far from it")
    front_behind: float = param(60.0, 0.0, INF, high_open=True,
                                doc="fine window behind the front")
    front_ahead: float = param(15.0, 0.0, INF, high_open=True,
                               doc="fine window ahead of the front")
    growth: float = param(1.1, 1.0, INF, high_open=True, doc="column growth factor")
    ahead: float = param(100.0, 0.0, INF, low_open=True, high_open=True,
                         doc="bed ahead of the front (grains)")
    threshold: float = param(0.1, 0.0, INF, low_open=True, high_open=True,
                             doc="front: h = h_bed + this")
    surface_condition: str = param(SURFACE_CONDITION, choices=SURFACE_CONDITIONS,
                                   doc="the free-surface condition (the paper's: dz)")
    mass_window: float = param(1200.0, 0.0, INF, low_open=True, high_open=True,
                               doc="the target window_mass: the whole mass (bed included) "
                                   "over this many grains behind the front")

    def _check_consistency(self):
        if not self.dx_front <= self.dx_far:
            raise ParameterError(f"wave mesh: need dx_front <= dx_far; got dx_front = "
                                 f"{self.dx_front:g}, dx_far = {self.dx_far:g}")
        if not self.front_ahead < self.ahead < self.L - self.front_behind:
            raise ParameterError(f"wave mesh: the front is held ahead = {self.ahead:g} grains "
                                 f"from the inflow; it must lie in ({self.front_ahead:g}, "
                                 f"{self.L - self.front_behind:g}) (front_ahead, L - "
                                 "front_behind)")

    @property
    def front(self) -> float:
        return self.L - self.ahead

    def measures(self, wave) -> dict:
        """The measures of ``wave`` that the wave targets read (its front at this
        mesh's threshold, the window mass over :attr:`mass_window`)."""
        return wave.measures(self.threshold, self.mass_window)

    def build(self):
        xv = front_graded_vertices(self.L, self.front, self.dx_front, self.dx_far,
                                   self.front_behind, self.front_ahead, self.growth)
        return structured_mesh(self.L, 2, self.Nz, "tri", 1, np.linspace(0.0, 1.0, self.Nz + 1),
                               periodic=False, x_vertices=xv)


def _material(P):
    """The material and scales of a parameter dict."""
    return Material(**{k: P[k] for k in _MATERIAL}), Scales(**{k: P[k] for k in _SCALES})


def _blend(P0, P1, s):
    """The parameters a fraction ``s`` of the way from ``P0`` to ``P1``: numbers
    linearly; a choice (the material's ``mixing``) is not interpolated, and a path
    between two choices is refused."""
    out = {}
    for k, v1 in P1.items():
        v0 = P0[k]
        if isinstance(v1, str) or isinstance(v0, str):
            if v0 != v1:
                raise ParameterError(f"{k}: no path from {v0!r} to {v1!r}: the wave model "
                                     "follows a wave through numbers only")
            out[k] = v1
        else:
            out[k] = v0 + s * (v1 - v0)
    return out


def h_stop_of(P) -> float:
    """``h_stop`` of a parameter dict (``slope``, the material's and the scales')."""
    from ..steady.thresholds import first_integral

    return first_integral(P["slope"], *_material(P)).fold()[0]


class WaveModel:
    """Travelling waves of changing materials on one open mesh (see the module
    docstring).

    ``start``: ``(rho, h, speed, h_bed, x_col, s_lev)`` of a converged wave (a
    ``wave.npz``) of the material ``start_material``/``start_scales`` at
    ``start_slope``; the first evaluation of every (slope, condition) continues from
    it.  ``arclength_points``: where the homotopy's natural steps stop, its path is
    followed by pseudo-arclength for at most this many points (past a fold of the
    path); 0: no wave there (cheaper in a fit, where such a point is a trial step
    the optimizer shortens anyway)."""

    def __init__(self, start, start_slope: float, start_material: Material,
                 start_scales: Scales | None = None, mesh: WaveMesh | None = None,
                 max_halvings: int = 8, maxiter: int = 8, arclength_points: int = 12,
                 log=None):
        self.mesh = mesh or WaveMesh()
        self.ref = self.mesh.build()
        rho, h, speed, h_bed, x_col, s_lev = start
        self.start_rho, self.start_h = place_on(self.ref, rho, h, x_col, s_lev)
        self.start_speed, self.start_h_bed = float(speed), float(h_bed)
        self.start_params = {"slope": float(start_slope), **start_material.as_dict(),
                             **(start_scales or Scales()).as_dict()}
        self.max_halvings, self.maxiter = int(max_halvings), int(maxiter)
        self.arclength_points = int(arclength_points)  # past a fold of a homotopy's path
        self.log = log or (lambda s: None)
        self.states: dict = {}  # (slope, condition, value) -> (parameters, unknowns, problem)
        self.solves = 0  # Newton solves done
        self.valid: set = set()  # keys whose last solve gave a wave that fits the mesh
        self.tangents: dict = {}  # key -> (parameters, free names, d unknowns / d free)
        self.last_newton = None  # the Newton result of the last stage solved

    @classmethod
    def from_file(cls, path, start_slope, start_material, start_scales=None, **kw):
        """The model started from a wave file (a ``wave.npz``, read by
        :func:`~pft_fem.travelling.wavefile.load_wave`: a
        :class:`~pft_fem.travelling.wavefile.WaveFileError` names what is wrong)."""
        w = load_wave(path, need=("speed", "h_bed", "grid"))
        start = (w.rho, w.h, w.speed, w.h_bed, w.x_col, w.s_lev)
        return cls(start, start_slope, start_material, start_scales, **kw)

    # -- parameters ----------------------------------------------------------------------
    @staticmethod
    def _apply(twp, P, cond):
        """Set the parameters ``P`` (and the wave's condition ``cond``) on ``twp``."""
        twp.set_parameters(**{k: v for k, v in P.items() if k not in WAVE_CONDITIONS})
        if cond == "given_excess_mass":
            twp.set_parameters(excess_mass=P[cond])
        else:
            twp.set_parameters(h_bed=P[cond] * h_stop_of(P))

    def new_problem(self, P, fixed, mass=None):
        """A travelling-wave problem of the parameters ``P`` on this mesh."""
        prob = AvalancheProblem(self.ref, P["slope"], *_material(P),
                                surface_condition=self.mesh.surface_condition,
                                inflow_thickness=self.start_h_bed)
        return TravellingWaveProblem(prob, self.mesh.front, self.mesh.threshold, fixed, mass)


    def _start(self, key):
        """Parameters, unknowns and problem of the start wave moved to the condition of
        ``key`` (the start material's wave at this slope and condition)."""
        P = dict(self.start_params)
        mass0 = float(self.ref.column_weights() @ (self.start_h - self.start_h_bed))
        twp = self.new_problem(P, "excess_mass", mass0)
        x = twp.start_from(self.start_rho, self.start_h, self.start_speed, self.start_h_bed)
        try:
            wave = twp.solve(x, maxiter=2 * self.maxiter)
        except ConvergenceError as e:
            raise ParameterError(f"the wave start is not a travelling wave of the starting "
                                 f"material at slope {P['slope']:g} on the wave mesh "
                                 f"({_short(e)}): give a wave.npz of that material") from None
        self.solves += 1
        x = twp.pack(wave.rho, wave.h, wave.speed, wave.h_bed)
        slope, cond, value = key
        if slope != P["slope"]:
            P1 = {**P, "slope": slope, "given_excess_mass": mass0}
            x = self._homotopy_or_fail(twp, x, {**P, "given_excess_mass": mass0}, P1, cond)
            P = P1
        if cond == "given_excess_mass":
            P0 = {**P, cond: mass0}
        else:
            hs = h_stop_of(P)
            phase = twp.phase_col
            twp = TravellingWaveProblem(twp.problem, None, self.mesh.threshold, "h_bed")
            twp.phase_col = phase
            x = x[:-1]
            P0 = {**P, cond: twp.h_bed / hs}
        P1 = {**P0, cond: value}
        x = self._homotopy_or_fail(twp, x, P0, P1, cond)
        self.log(f"start wave moved to slope {slope:g}, {cond[6:]} = {value:g}: speed "
                 f"{twp.wave(x).speed:.5g}")
        return P1, x, twp

    def _homotopy_or_fail(self, twp, x, P0, P1, cond):
        x1 = self._homotopy(twp, x, P0, P1, cond)
        if x1 is None:
            raise ParameterError(f"no wave of the starting material at slope {P1['slope']:g}, "
                                 f"{cond[6:]} = {P1.get(cond, math.nan):g} on the wave mesh "
                                 "(continued from the start wave; see the log)")
        return x1

    # -- one wave ------------------------------------------------------------------------
    def solve(self, slope, condition, value, material: Material, scales: Scales | None = None):
        """The wave of ``material`` at ``slope`` with ``condition`` (one of
        :data:`WAVE_CONDITIONS`) equal to ``value`` (a
        :class:`~pft_fem.travelling.wave.TravellingWave`), or None if there is none on
        this mesh (the reason is logged)."""
        if condition not in WAVE_CONDITIONS:
            raise ParameterError(f"unknown wave condition {condition!r}; valid: "
                                 f"{', '.join(WAVE_CONDITIONS)}")
        key = (float(slope), condition, float(value))
        if key not in self.states:
            self.states[key] = self._start(key)
        P0, x0, twp = self.states[key]
        target = {"slope": float(slope), **material.as_dict(), **(scales or Scales()).as_dict(),
                  condition: float(value)}
        x = self._homotopy(twp, x0, P0, target, condition)
        self.valid.discard(key)
        if x is None:  # keep the last good wave and its parameters
            self._apply(twp, P0, condition)
            twp.split(x0)
            return None
        self.states[key] = (target, x, twp)
        wave = twp.wave(x, self.last_newton)
        reason = self._does_not_fit(wave)
        if not reason:
            self.valid.add(key)
        else:
            self.log(f"wave at slope {slope:g}, {condition[6:]} = {value:g}: {reason}")
            return None
        return wave

    def _homotopy(self, twp, x, P0, P1, cond):
        """Unknowns at ``P1`` from those at ``P0`` (None on failure): the parameters
        interpolated linearly (a given excess mass geometrically, in steps of at most
        20 %), Newton at each stage from a secant predictor."""
        s, prev = 0.0, None
        tangent = self._tangent(P0, P1)
        mass = cond == "given_excess_mass"
        ratio = abs(math.log(P1[cond] / P0[cond])) if mass else 0.0
        ds = ds_max = 1.0 if ratio < 0.2 else 0.2 / ratio
        xs = x
        while s < 1.0:
            sn = min(1.0, s + ds)
            P = _blend(P0, P1, sn)
            if mass:
                P[cond] = P0[cond] ** (1 - sn) * P1[cond] ** sn
            if prev is not None:
                guess = xs + (sn - s) / (s - prev[0]) * (xs - prev[1])
            else:
                guess = xs if tangent is None else xs + sn * tangent
            try:
                self._apply(twp, P, cond)
                wave = self._newton(twp, guess)
            except (ConvergenceError, ParameterError, ValueError, np.linalg.LinAlgError) as e:
                ds *= 0.5
                if ds < 0.5 ** self.max_halvings:
                    if self.arclength_points <= 0:
                        self.log(f"no wave: the homotopy stopped at {s:.4g} of the way "
                                 f"({_short(e)})")
                        self._apply(twp, P0, cond)
                        return None
                    self.log(f"the homotopy's natural steps stopped at {s:.4g} of the way "
                             f"({_short(e)}); following its path by arclength")
                    return self._arclength(twp, xs, P0, P1, cond, s)
                continue
            prev, xs, s = (s, xs), twp.pack(wave.rho, wave.h, wave.speed, wave.h_bed), sn
            ds = min(1.5 * ds, ds_max)
        return xs

    def _newton(self, twp, guess):
        """Newton from ``guess``; one that stops converging slowly at a small residual
        (close to a fold, where the Jacobian is nearly singular and Newton's rate is
        linear) goes on from its last iterate for as many iterations again."""
        try:
            wave = twp.solve(guess, maxiter=self.maxiter)
        except ConvergenceError as e:
            slow = (e.x is not None and e.iterations >= self.maxiter and len(e.residuals) > 2
                    and e.residuals[-1] < 1e-6 and e.residuals[-1] < e.residuals[-2])
            if not slow:
                raise
            self.solves += 1
            wave = twp.solve(e.x, maxiter=2 * self.maxiter)
        self.solves += 1
        self.last_newton = wave.newton
        return wave

    def _arclength(self, twp, x, P0, P1, cond, s0):
        """The homotopy's path continued by pseudo-arclength in its fraction ``s`` from
        ``s0`` (so that a fold of the path is passed); Newton at ``s = 1`` once the path
        gets there, None if it does not (it turns back, ends, or takes more than
        :attr:`arclength_points` points: a path that long is no nearby wave)."""
        from ..travelling.continuation import continue_family

        path = _Path(self, twp, P0, P1, cond, s0)
        self._apply(twp, path.at(s0), cond)
        last = {"x": x}

        def leaves(w):
            if path.s >= 1.0:
                return "reached the end"
            if path.s < s0 - 0.5:
                return "turned back"
            return None

        fam = continue_family(path, twp.wave(x), "s", ds=0.1, steps=self.arclength_points,
                              direction=1.0,
                              ds_max=1.0, maxiter=self.maxiter, pscale=1.0, leaves=leaves,
                              on_point=lambda pt: last.update(x=twp.pack(
                                  pt.wave.rho, pt.wave.h, pt.wave.speed, pt.wave.h_bed)))
        self.solves += len(fam.points)
        if path.s < 1.0:
            self.log(f"no wave: the homotopy's path {fam.stopped} (s = {path.s:.4g})")
            self._apply(twp, path.at(s0), cond)
            return None
        self._apply(twp, P1, cond)
        try:
            wave = twp.solve(last["x"], maxiter=2 * self.maxiter)
        except ConvergenceError as e:
            self.log(f"no wave at the end of the homotopy's path ({_short(e)})")
            return None
        self.solves += 1
        self.last_newton = wave.newton
        self.log(f"homotopy passed a fold of its path ({len(fam.points)} arclength points)")
        return twp.pack(wave.rho, wave.h, wave.speed, wave.h_bed)

    def _tangent(self, P0, P1):
        """The first-order change of the unknowns from ``P0`` to ``P1`` if the last
        derivatives were taken at ``P0`` and only their parameters change (the
        predictor of a fit's next evaluation), else None."""
        for P, free, DX in self.tangents.values():
            if P == P0 and all(P1[k] == P0[k] for k in P1 if k not in free):
                return DX @ np.array([P1[k] - P0[k] for k in free])
        return None

    # -- a fitted wave across slopes -----------------------------------------------------
    def slope_family(self, wave, low: float, high: float, ds: float = 0.2,
                     max_points: int = 400, on_point=None):
        """The family of ``wave`` in the slope at its excess mass (the bed thickness
        free), from its slope down to ``low`` and up to ``high`` (tan phi), by
        :func:`~pft_fem.travelling.continuation.continue_family` on this mesh.
        Returns ``(points, stopped)``: ``[(slope, wave)]`` ordered by slope (the
        start included) and, per direction, why that side ended (a bound, the wave
        filling three quarters of the mesh behind its front, a fold of the family in
        the slope, or no converged wave); ``ds`` is the first arclength step (the
        steps then adapt, up to 8 ds)."""
        from ..travelling.continuation import continue_family

        p = wave.problem
        if not low <= p.slope <= high:
            raise ParameterError(f"slope family: the wave's slope {p.slope:g} is outside "
                                 f"[{low:g}, {high:g}]")
        P = {"slope": p.slope, **p.material.as_dict(), **p.scales.as_dict()}
        mass = float(self.ref.column_weights() @ (wave.h - wave.h_bed))
        found, stopped = {p.slope: wave}, {}

        for direction, name in ((-1.0, "down"), (1.0, "up")):
            twp = self.new_problem(P, "excess_mass", mass)
            w0 = twp.solve(twp.start_from(wave.rho, wave.h, wave.speed, wave.h_bed))
            last = {"slope": p.slope}

            def leaves(w, direction=direction, last=last):
                if (w.problem.slope - last["slope"]) * direction < 0:
                    return (f"turns back: a fold near slope {last['slope']:.6g}, no wave of "
                            f"this mass {'below' if direction < 0 else 'above'} it")
                reason = self._does_not_fit(w)
                m = self.mesh.measures(w)
                room = m["x_front"] - float(self.ref.x_col[0])
                if reason is None and m["width"] > 0.75 * room:
                    reason = (f"fills the domain (width {m['width']:.4g} of the {room:.4g} "
                              "grains behind the front): make the wave mesh longer")
                return reason or vanishes(m["h_max"], w.h_bed)

            def keep(pt, last=last):
                last["slope"] = pt.parameter
                found[pt.parameter] = pt.wave
                if on_point:
                    on_point(pt)

            fam = continue_family(twp, w0, "slope", ds, max_points, (low, high), direction,
                                  ds_max=8.0 * ds, maxiter=self.maxiter, on_point=keep,
                                  leaves=leaves)
            stopped[name] = fam.stopped
            self.solves += len(fam.points)
            # a point past a bound belongs to the other side of it: drop it
            for k in [k for k in found if not low <= k <= high]:
                del found[k]
        return sorted(found.items()), stopped

    def _does_not_fit(self, wave):
        m = self.mesh.measures(wave)
        if m["x_front"] - m["width"] <= float(self.ref.x_col[0]) + 2.0:
            return (f"its tail reaches the outflow (width {m['width']:.4g} on a domain of "
                    f"{self.mesh.L:g}): make the wave mesh longer")
        return None

    def has_wave(self, key) -> bool:
        """Whether the last solve at ``key`` gave a wave that fits the mesh."""
        return key in self.valid

    # -- derivatives -------------------------------------------------------------------
    def sensitivities(self, slope, condition, value, free, targets=WAVE_TARGETS,
                      rel: float = 1e-6):
        """``{target: d target / d p}`` (arrays over ``free``) of the last wave solved at
        (slope, condition, value), by the implicit function theorem (module
        docstring)."""
        P, x, twp = self.states[(float(slope), condition, float(value))]
        lu = twp.factorize(x)
        out = {t: np.zeros(len(free)) for t in targets}
        DX = np.zeros((len(x), len(free)))
        for j, p in enumerate(free):
            e = rel * max(abs(P[p]), 1e-3)
            self._apply(twp, {**P, p: P[p] + e}, condition)
            up, r_up = twp.problem, twp.residual(x)
            self._apply(twp, {**P, p: P[p] - e}, condition)
            dn, r_dn = twp.problem, twp.residual(x)
            dx = DX[:, j] = -lu.solve((r_up - r_dn) / (2 * e))
            twp.problem = up  # the perturbed problems again, not built twice
            m_up = self.mesh.measures(twp.wave(x + e * dx))
            twp.problem = dn
            m_dn = self.mesh.measures(twp.wave(x - e * dx))
            for t in targets:
                out[t][j] = (m_up[t] - m_dn[t]) / (2 * e)
        self._apply(twp, P, condition)
        twp.split(x)
        self.tangents[(float(slope), condition, float(value))] = (dict(P), tuple(free), DX)
        return out

    # -- persistence --------------------------------------------------------------------
    def save(self, folder):
        """Every converged wave (one ``wave_model_<i>.npz`` per slope and condition), so
        that a resumed fit continues from them."""
        from ..io import save_npz

        folder = Path(folder)
        for i, (key, (P, x, _)) in enumerate(sorted(self.states.items())):
            num = {k: v for k, v in P.items() if not isinstance(v, str)}
            text = {k: v for k, v in P.items() if isinstance(v, str)}
            save_npz(folder / f"wave_model_{i}.npz", x=x, names=np.array(list(num)),
                     values=np.array(list(num.values()), dtype=float),
                     text_names=np.array(list(text), dtype=str),
                     text_values=np.array(list(text.values()), dtype=str), slope=key[0],
                     condition=np.array(key[1]), value=key[2])

    def load(self, folder) -> int:
        """Waves saved by :meth:`save` on this mesh; returns how many."""
        n = 0
        for path in sorted(Path(folder).glob("wave_model_*.npz")):
            try:
                with np.load(path, allow_pickle=False) as z:
                    x, names, values = z["x"], [str(k) for k in z["names"]], z["values"]
                    text = dict(zip([str(k) for k in z["text_names"]],
                                    [str(v) for v in z["text_values"]], strict=True)) \
                        if "text_names" in z.files else {}
                    key = (float(z["slope"]), str(z["condition"]), float(z["value"]))
            except (OSError, KeyError, ValueError, EOFError):
                continue
            cond = key[1]
            if cond not in WAVE_CONDITIONS:
                continue
            fixed = "excess_mass" if cond == "given_excess_mass" else "h_bed"
            P = {**{k: float(v) for k, v in zip(names, values, strict=True)}, **text}
            if any(k not in P for k in _MATERIAL + _SCALES):  # an older version's waves
                continue
            if any(P[k] != v for k, v in self.start_params.items() if isinstance(v, str)):
                continue  # another mixing family's waves: no path leads from them
            n_expect = self.ref.N + self.ref.ncol + (2 if fixed == "excess_mass" else 1)
            if x.shape != (n_expect,):
                continue
            twp = self.new_problem(P, fixed, P.get("given_excess_mass"))
            self._apply(twp, P, cond)
            rho, h, c, hb = twp.split(x)
            twp.start_from(rho, h, c)  # the phase condition at the saved wave's front
            self.states[key] = (P, x, twp)
            n += 1
        return n


class _Path:
    """A homotopy ``P(s)`` between two parameter sets as a one-parameter problem that
    :func:`~pft_fem.travelling.continuation.continue_family` can follow (the
    :class:`~pft_fem.travelling.wave.TravellingWaveProblem` calls it makes)."""

    def __init__(self, model, twp, P0, P1, cond, s0):
        self.model, self.twp, self.P0, self.P1, self.cond = model, twp, P0, P1, cond
        self.s = float(s0)

    def at(self, s):
        P = _blend(self.P0, self.P1, s)
        if self.cond == "given_excess_mass":
            P[self.cond] = self.P0[self.cond] ** (1 - s) * self.P1[self.cond] ** s
        return P

    def parameter(self, name):
        return self.s

    def set_parameter(self, name, value):
        self.s = float(value)
        try:
            self.model._apply(self.twp, self.at(self.s), self.cond)
        except (ParameterError, ValueError) as e:  # a step past a parameter's range
            raise ConvergenceError(f"the homotopy's path left the parameters' range at "
                                   f"s = {self.s:.4g} ({_short(e)})", [], [], None) from None

    def __getattr__(self, name):  # pack, residual, jacobian, wave, fixed, ...
        return getattr(self.twp, name)


def _short(e) -> str:
    what = getattr(e, "what", None) or str(e)
    return what.splitlines()[0][:160]
