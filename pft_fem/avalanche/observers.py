"""Observers of an avalanche run: VTU/PVD series, checkpoints, time series, profiles.

The solver never writes files; these :class:`~pft_fem.avalanche.run.Observer`
classes are handed the outputs by :class:`~pft_fem.avalanche.run.AvalancheRun`.
Every file is written whole (temporary file in the same folder, then rename),
so a killed run leaves valid files behind.

VTU files hold the deformed mesh at the resolution of the degrees of
freedom (the tensor grid of columns x levels, the periodic column repeated at
``x = L``), as quadrilaterals with point data ``rho``, ``velocity``
(``v_x``, ``v_z``), ``q``, ``delta`` (local slope), ``h``, ``J``; a second
series holds the surface line ``z = h(x)`` with ``h``, ``J``,
``surface_velocity``, ``static_layer``.  The PVD index files list them with
their times, so ParaView (and pyvista) read the series with the moving
geometry.
"""

from __future__ import annotations

import json
import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..io import atomic_path, atomic_write
from ..laws import stress_partition
from .diagnostics import column_profiles_of
from .run import Observer

__all__ = ["VTUSeries", "Checkpoint", "Checkpointer", "TimeSeriesWriter", "ProfileRecorder",
           "FinalState", "write_timeseries", "grid_fields", "save_npz"]


def save_npz(path, **arrays):
    """``np.savez`` written whole (temporary file, then rename)."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, **arrays)
            fh.flush()
            os.fsync(fh.fileno())
    return Path(path)


def _x_derivative(f, x, L, periodic):
    """Second-order ``df/dx`` along the first axis on the (possibly graded) columns."""
    if not periodic:
        return np.gradient(f, x, axis=0)
    dxp = np.diff(np.concatenate([x, [L]]))
    dxm = np.roll(dxp, 1)
    shape = (-1,) + (1,) * (f.ndim - 1)
    dxp, dxm = dxp.reshape(shape), dxm.reshape(shape)
    return ((np.roll(f, -1, 0) - f) / dxp * dxm + (f - np.roll(f, 1, 0)) / dxm * dxp) / (dxp + dxm)


def grid_fields(problem, state, cols=None):
    """Point coordinates, quad cells and point data on the dof grid (periodic: column 0
    repeated at ``x = L``)."""
    ref = problem.ref
    cols = cols or column_profiles_of(problem, state)
    nc, nl = ref.ncol, ref.nlev
    h = state.h
    if ref.periodic:
        idx = np.concatenate([np.arange(nc), [0]])  # repeat column 0 at x = L
        xc = np.concatenate([ref.x_col, [ref.L]])
    else:
        idx, xc = np.arange(nc), ref.x_col
    m = len(idx)
    X = np.repeat(xc, nl)
    hh = h[idx]
    Z = np.tile(ref.s_lev, m) * np.repeat(hh, nl)
    rho = state.rho.reshape(nc, nl)[idx].ravel()
    vx = cols["vx"][idx].ravel()
    # v_z = -d(psi)/dx|_z from the stream function on the grid (for display)
    _, _, _, Psi = problem.column_velocity(state.rho, h)
    fac = problem.C * cols["delta"] / problem.slope
    psi = (fac * h**2.5)[:, None] * Psi
    psi_x = _x_derivative(psi, ref.x_col, ref.L, ref.periodic)
    psi_s = np.gradient(psi, ref.s_lev, axis=1)
    hx = _x_derivative(h, ref.x_col, ref.L, ref.periodic)
    vz = -(psi_x - (ref.s_lev[None, :] * hx[:, None] / h[:, None]) * psi_s)
    vz = vz[idx].ravel()
    pts = np.column_stack([X, Z, np.zeros_like(X)])
    g = np.arange(m * nl).reshape(m, nl)
    quads = np.column_stack([g[:-1, :-1].ravel(), g[1:, :-1].ravel(), g[1:, 1:].ravel(),
                             g[:-1, 1:].ravel()])
    data = {
        "rho": rho,
        "velocity": np.column_stack([vx, vz, np.zeros_like(vx)]),
        "q": stress_partition(rho, problem.material.u),
        "delta": np.repeat(cols["delta"][idx], nl),
        "h": np.repeat(hh, nl),
        "J": np.repeat(cols["flux"][idx], nl),
    }
    line_pts = np.column_stack([xc, hh, np.zeros_like(xc)])
    lines = np.column_stack([np.arange(m - 1), np.arange(1, m)])
    line_data = {"h": hh, "J": cols["flux"][idx], "surface_velocity": cols["surface_velocity"][idx],
                 "static_layer": cols["static_layer"][idx]}
    return pts, quads, data, line_pts, lines, line_data


def _write_pvd(path, entries):
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    coll = ET.SubElement(root, "Collection")
    for t, f in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=f)
    with atomic_write(path, "w") as fh:
        fh.write(ET.tostring(root, encoding="unicode"))


class VTUSeries(Observer):
    """PVD/VTU writer for the fields and the surface line: the initial state,
    every ``every``-th output (0: none between), the last one, and the state a
    run stops at."""

    def __init__(self, folder, prefix="avalanche", every: int = 1):
        self.folder = Path(folder)
        self.prefix = prefix
        self.every = int(every)
        self.entries: list[tuple[float, str, str]] = []

    def initial(self, run, out):
        self.write(run.problem, out.state, out.columns)

    def output(self, run, out):
        if (self.every and out.index % self.every == 0) or out.final or out.stopping:
            self.write(run.problem, out.state, out.columns)

    def state_dict(self):
        return {"vtu": [list(e) for e in self.entries]}

    def load_state(self, d, t):
        self.restore(d["vtu"])

    def write(self, problem, state, cols=None):
        import meshio

        self.folder.mkdir(parents=True, exist_ok=True)
        pts, quads, data, lp, lines, ld = grid_fields(problem, state, cols)
        k = len(self.entries)
        f2 = f"{self.prefix}_{k:05d}.vtu"
        f1 = f"{self.prefix}_surface_{k:05d}.vtu"
        with atomic_path(self.folder / f2) as tmp:
            meshio.write(tmp, meshio.Mesh(pts, [("quad", quads)], point_data=data),
                         file_format="vtu")
        with atomic_path(self.folder / f1) as tmp:
            meshio.write(tmp, meshio.Mesh(lp, [("line", lines)], point_data=ld),
                         file_format="vtu")
        self.entries.append((float(state.t), f2, f1))
        self._index()
        return self.folder / f2

    def _index(self):
        _write_pvd(self.folder / f"{self.prefix}.pvd", [(t, f) for t, f, _ in self.entries])
        _write_pvd(self.folder / f"{self.prefix}_surface.pvd",
                   [(t, f) for t, _, f in self.entries])

    def restore(self, entries):
        """Continue a series after a resume (drops files written after the checkpoint)."""
        self.entries = [tuple(e) for e in entries]
        keep = {f for _, a, b in self.entries for f in (a, b)}
        for p in self.folder.glob(f"{self.prefix}_*.vtu"):
            if p.name not in keep:
                p.unlink()
        self._index()

    @property
    def pvd(self):
        return self.folder / f"{self.prefix}.pvd"


class Checkpoint:
    """Checkpoint file (``.npz``): stepper state, run and observer state, metadata."""

    def __init__(self, path):
        self.path = Path(path)

    def save(self, stepper, extra: dict):
        data = {k: np.asarray(v) for k, v in stepper.checkpoint_data().items()}
        data["extra"] = np.array(json.dumps(extra, default=float))
        save_npz(self.path, **data)

    def load(self):
        with np.load(self.path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        extra = json.loads(str(d.pop("extra")))
        return d, extra

    def exists(self):
        return self.path.exists()


class Checkpointer(Observer):
    """Writes a checkpoint every ``every`` outputs and at the last one; ``meta``
    is stored with it (e.g. the hash of the case, checked on resume).  Attach it
    after the observers whose state it saves."""

    def __init__(self, path, every: int = 5, meta: dict | None = None):
        self.file = Checkpoint(path)
        self.every = int(every)
        self.meta = dict(meta or {})

    def output(self, run, out):
        if out.index % self.every == 0 or out.final:
            run.stepper.invalidate_jacobian()  # so that a resumed run is identical
            self.file.save(run.stepper, {**self.meta, **run.checkpoint_state()})


class TimeSeriesWriter(Observer):
    """``timeseries.csv``: the tracker's snapshots, rewritten whole at each output."""

    def __init__(self, path):
        self.path = Path(path)

    def output(self, run, out):
        write_timeseries(self.path, run.tracker.rows())

    def finish(self, run, outcome):
        write_timeseries(self.path, run.tracker.rows())


class ProfileRecorder(Observer):
    """``profiles.npz``: h, surface velocity and static layer of every column at
    every output (for the space-time and history plots)."""

    KEYS = ("h", "surface_velocity", "static_layer")

    def __init__(self, path):
        self.path = Path(path)
        self.data = {"t": [], "frame_position": [], **{k: [] for k in self.KEYS}}
        self.x = None
        self.meta = {}

    def _add(self, run, out):
        self.x = run.problem.ref.x_col
        self.meta = {"periodic": run.problem.ref.periodic, "L": run.problem.ref.L}
        self.data["t"].append(out.state.t)
        self.data["frame_position"].append(out.snapshot.frame_position)
        for k in self.KEYS:
            self.data[k].append(np.asarray(out.columns[k], float))

    def initial(self, run, out):
        self._add(run, out)

    def output(self, run, out):
        self._add(run, out)
        self.save()

    def finish(self, run, outcome):
        self.x = run.problem.ref.x_col
        self.meta = {"periodic": run.problem.ref.periodic, "L": run.problem.ref.L}
        self.save()

    def save(self):
        save_npz(self.path, x=self.x, **self.meta,
                 **{k: np.asarray(v) for k, v in self.data.items()})

    def load_state(self, d, t):
        if self.path.exists():
            with np.load(self.path) as z:
                keep = z["t"] <= t + 1e-9
                self.data = {k: list(z[k][keep]) for k in self.data}


class FinalState(Observer):
    """``final_state.npz`` (t, rho, h) when the run ends."""

    def __init__(self, path):
        self.path = Path(path)

    def finish(self, run, outcome):
        s = run.stepper.state
        save_npz(self.path, t=s.t, rho=s.rho, h=s.h)


def write_timeseries(path, rows, extra_columns=None):
    import csv

    if not rows:
        return path
    cols = list(rows[0])
    with atomic_write(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for r in rows:
            w.writerow([f"{r[c]:.10g}" if isinstance(r[c], float) else r[c] for c in cols])
    return path
