r"""The model of each kind of table: its values at a material and its residuals.

Residuals are ``(model - measured) / sigma`` (sigma defaults to 1, i.e. the fit is
unweighted in the measured units).  Depths ``h_stop``, ``h_start`` are compared
through :math:`1/h`, scaled back to depth units,
:math:`r = (1/h_m - 1/h_o)\,h_o^2/\sigma`: the same as :math:`(h_o - h_m)/\sigma` to
first order, but continuous where the model's depth becomes infinite (below
:math:`\delta_{stop}` or :math:`\delta_{start}`), so the optimizer never sees an
infinite residual.

Every kind's model is a :class:`TableModel` (:data:`MODELS`, by kind): the fit asks it
for residuals, for their derivatives where it has its own (the waves' implicit-function
derivatives; the others are differenced by the fit) and for what a resumed fit must
restore (the waves' last residuals, from which the penalty of an evaluation without a
wave is built).
"""

from __future__ import annotations

import math

import numpy as np

from ..nonlinear import ConvergenceError
from ..params import Material, Scales
from ..steady.thresholds import first_integral, h_start
from .data import DataError, Dataset

__all__ = ["WAVE_PENALTY", "TableModel", "StabilityModel", "CurveModel", "WaveTableModel",
           "MODELS", "model_of", "dataset_residuals", "wave_jacobian"]

#: the residual (in sigmas) of a target where the model has no value (no wave; no
#: steady flow of that depth, or its solve failed at these parameters)
WAVE_PENALTY = 100.0


def _sigma(ds, name):
    return ds.columns.get(f"sigma_{name}", ds.columns.get("sigma", np.ones(len(ds))))


class TableModel:
    """The interface of a kind's model (the base evaluates nothing)."""

    #: the model gives the derivatives of its residuals (:meth:`jacobian`); else the fit
    #: differences them
    analytic_jacobian = False
    #: the model's velocities may follow the soft-grain fluid law (else rigid grains only)
    soft_law = True
    #: the residuals depend on :meth:`memory` as well as on the parameters
    stateful = False

    def values(self, ds: Dataset, m: Material, fluid_law=None, scales: Scales | None = None):
        """Model values (same layout as the data)."""
        raise NotImplementedError

    def residuals(self, ds: Dataset, m: Material, fluid_law=None,
                  scales: Scales | None = None) -> np.ndarray:
        """``(model - measured) / sigma`` of the table's targets."""
        raise NotImplementedError

    def jacobian(self, ds: Dataset, free) -> np.ndarray:
        """``d residual / d p`` at the last evaluation (``analytic_jacobian`` models)."""
        raise NotImplementedError

    def memory(self, ds: Dataset) -> list:
        """What the next evaluation's residuals depend on besides the parameters
        (flattened; a resumed fit restores it with :meth:`restore`)."""
        return []

    def restore(self, ds: Dataset, values) -> None:
        """Take back :meth:`memory` from the iterator ``values``."""


class StabilityModel(TableModel):
    """``h_stop`` (the fold of the first integral) and ``h_start``, compared in their
    inverse."""

    def values(self, ds, m, fluid_law=None, scales=None):
        inv_stop = np.array([1.0 / first_integral(s, m, scales).fold()[0] for s in ds.slope])
        inv_start = 1.0 / np.atleast_1d(h_start(ds.slope, m, scales))
        return {"inv_h_stop": inv_stop, "inv_h_start": inv_start}

    def residuals(self, ds, m, fluid_law=None, scales=None):
        mod = self.values(ds, m, fluid_law, scales)
        res = []
        for name in ("h_stop", "h_start"):
            obs = ds.columns[name]
            sig = _sigma(ds, name)
            ok = np.isfinite(obs)
            res.append((mod[f"inv_{name}"][ok] - 1.0 / obs[ok]) * obs[ok] ** 2 / sig[ok])
        return np.concatenate(res)


class CurveModel(TableModel):
    """One column of the flow rule (``froude``, ``velocity_ratio``, ``static_layer``)
    at each row's depth ``h_over_h_stop`` (default 1.5); zero where the slope does not
    flow, :data:`WAVE_PENALTY` where the flow rule has no value."""

    def values(self, ds, m, fluid_law=None, scales=None):
        from ..steady.chute import flow_rule

        out = np.full(len(ds), np.nan)
        ratios = ds.columns.get("h_over_h_stop", np.full(len(ds), 1.5))
        key = ds.targets[0]
        for s in np.unique(ds.slope):
            idx = np.nonzero(ds.slope == s)[0]
            if not first_integral(s, m, scales).flows:
                out[idx] = 0.0
                continue
            try:
                fr = flow_rule([s], ratios[idx], m, scales, keep_profiles=False,
                               fluid_law=fluid_law)
            except (ValueError, ConvergenceError):  # no such flow at these parameters
                continue
            order = np.argsort(ratios[idx], kind="stable")
            vals = np.empty(len(idx))
            vals[order] = fr[key]
            out[idx] = vals
        return {key: out}

    def residuals(self, ds, m, fluid_law=None, scales=None):
        key = ds.targets[0]
        mod = self.values(ds, m, fluid_law, scales)
        r = (mod[key] - ds.columns[key]) / _sigma(ds, key)
        return np.where(np.isfinite(r), r, WAVE_PENALTY)


class WaveTableModel(TableModel):
    """The measures of each row's travelling wave (:attr:`Dataset.model`, a
    :class:`~pft_fem.calibration.wave_model.WaveModel`); rigid grains only (the
    avalanche forms have no other law)."""

    analytic_jacobian = True
    soft_law = False
    stateful = True

    def values(self, ds, m, fluid_law=None, scales=None):
        """The measures of each row's wave (NaN where the model has none)."""
        if ds.model is None:
            raise DataError(f"{ds.source}: a wave table needs a wave model (the start wave "
                            "and its mesh: [wave_model] of a calibrate case)")
        cond = ds.condition
        out = {t: np.full(len(ds), np.nan) for t in ds.targets}
        for i, (s, v) in enumerate(zip(ds.slope, ds.columns[cond], strict=True)):
            w = ds.model.solve(float(s), cond, float(v), m, scales)
            if w is not None:
                meas = ds.model.mesh.measures(w)
                for t in ds.targets:
                    out[t][i] = meas[t]
        return out

    def residuals(self, ds, m, fluid_law=None, scales=None):
        """Residuals of a wave table; where the model has no wave, the row's last
        residual with a wave moved :data:`WAVE_PENALTY` further from zero (so that a step
        into a region without waves always costs more than the point it came from, and
        the optimizer's trust region shrinks back), or the penalty itself if the row
        never had a wave."""
        mod = self.values(ds, m, fluid_law, scales)
        res = []
        for t in ds.targets:
            obs, ok = ds.columns[t], np.isfinite(ds.columns[t])
            r = (mod[t][ok] - obs[ok]) / _sigma(ds, t)[ok]
            for j, i in enumerate(np.nonzero(ok)[0]):
                if np.isfinite(r[j]):
                    ds.last_valid[(int(i), t)] = float(r[j])
                else:
                    last = ds.last_valid.get((int(i), t))
                    r[j] = WAVE_PENALTY if last is None else last + math.copysign(
                        WAVE_PENALTY, last)
            res.append(r)
        return np.concatenate(res)

    def jacobian(self, ds, free):
        """From the implicit-function-theorem derivatives of
        :meth:`~pft_fem.calibration.wave_model.WaveModel.sensitivities` at the waves
        last computed; zero on a row without a wave (its residual is the constant
        penalty)."""
        cond = ds.condition
        rows = {t: np.zeros((len(ds), len(free))) for t in ds.targets}
        for i, (s, v) in enumerate(zip(ds.slope, ds.columns[cond], strict=True)):
            key = (float(s), cond, float(v))
            if key not in ds.model.states or not ds.model.has_wave(key):
                continue
            sens = ds.model.sensitivities(float(s), cond, float(v), list(free), ds.targets)
            for t in ds.targets:
                rows[t][i] = sens[t]
        out = []
        for t in ds.targets:
            ok = np.isfinite(ds.columns[t])
            out.append(rows[t][ok] / _sigma(ds, t)[ok, None])
        return np.vstack(out)

    def memory(self, ds):
        """The last residuals with a wave (NaN: none yet)."""
        return [ds.last_valid.get((i, t), math.nan) for t in ds.targets for i in range(len(ds))]

    def restore(self, ds, values):
        for t in ds.targets:
            for i in range(len(ds)):
                x = float(next(values))
                if math.isfinite(x):
                    ds.last_valid[(i, t)] = x


#: the model of each kind of table (:data:`~pft_fem.calibration.data.DATA_KINDS`)
MODELS = {
    "stability": StabilityModel(),
    "flow_rule": CurveModel(),
    "velocity_ratio": CurveModel(),
    "static_layer": CurveModel(),
    "wave": WaveTableModel(),
}


def model_of(kind) -> TableModel:
    """The model of a table (a :class:`Dataset`) or of a kind of table."""
    return MODELS[kind if isinstance(kind, str) else kind.kind]


def dataset_residuals(ds: Dataset, m: Material, fluid_law=None, scales: Scales | None = None):
    """``(model - measured) / sigma`` of one data set (``fluid_law``: the soft-grain law
    of the velocities, None for the rigid one; the depths do not depend on it); a wave
    target where the model has no wave is :data:`WAVE_PENALTY`.  Depths of a stability
    table are compared in their inverse, ``(1/h_model - 1/h) h^2 / sigma`` (to first order
    ``(h - h_model) / sigma``: the opposite sign), so that an infinite ``h_stop`` or
    ``h_start`` of the model gives a finite residual."""
    return model_of(ds).residuals(ds, m, fluid_law, scales)


def wave_jacobian(ds: Dataset, free) -> np.ndarray:
    """``d residual / d p`` of a wave table at the waves last computed for it (by
    :func:`dataset_residuals`): :meth:`WaveTableModel.jacobian`."""
    return MODELS["wave"].jacobian(ds, free)
