"""Observers of an avalanche run: VTU/PVD series, checkpoints, time series, profiles.

The solver never writes files; these :class:`~pft_fem.avalanche.run.Observer`
classes are handed the outputs by :class:`~pft_fem.avalanche.run.AvalancheRun`.
Every file is written whole (temporary file in the same folder, then rename),
so a killed run leaves valid files behind.

VTU files hold the solver's own mesh, deformed to ``z = s h(x, t)``: its cells
(triangles or quadrilaterals; for degree 2 the quadratic cells ``triangle6`` /
``quad9`` whose nodes are the dofs), on the points of the dof grid (columns x
levels; on the periodic domain the column ``x = 0`` is repeated at ``x = L``,
where the cells that close the period end), with point data ``rho``,
``velocity`` (``v_x``, ``v_z``), ``q``, ``delta`` (local slope), ``h``, ``J``.  A
second series holds the surface line ``z = h(x)`` with ``h``, ``J``,
``surface_velocity``, ``static_layer`` (NaN where the column rests:
:func:`~pft_fem.avalanche.diagnostics.static_layer_where_moving`).  Both carry
field data: ``TimeValue`` (the time, in ``sqrt(d/g)``), the run's parameters
(``slope``, ``angle_deg``, the material, the scales, ``h_stop``, ``h_bed``, ``L``) and
the units, as one-number arrays whose names say them (:data:`UNITS`; numbers only, so that
meshio reads the files too).  The PVD index files list the files with their
times, so ParaView (and pyvista) read the series with the moving geometry.
"""

from __future__ import annotations

import json
import os
import weakref
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..io import (
    OutputError,
    atomic_path,
    atomic_write,
    describe_os_error,
    file_mode,
    record,
    save_npz,
)
from ..laws import stress_partition
from .diagnostics import column_profiles_of, static_layer_where_moving
from .run import Observer

__all__ = ["VTUSeries", "Checkpoint", "Checkpointer", "TimeSeriesWriter", "ProfileRecorder",
           "FinalState", "LogWriter", "solver_cells", "write_paraview_script", "UNITS",
           "write_timeseries", "append_timeseries", "grid_fields",
           "vertical_exaggeration", "write_vtu", "write_pvd"]


def _x_derivative(f, x, L, periodic):
    """Second-order ``df/dx`` along the first axis on the (possibly graded) columns."""
    if not periodic:
        return np.gradient(f, x, axis=0)
    dxp = np.diff(np.concatenate([x, [L]]))
    dxm = np.roll(dxp, 1)
    shape = (-1,) + (1,) * (f.ndim - 1)
    dxp, dxm = dxp.reshape(shape), dxm.reshape(shape)
    return ((np.roll(f, -1, 0) - f) / dxp * dxm + (f - np.roll(f, 1, 0)) / dxm * dxp) / (dxp + dxm)


UNITS = {"unit of length: d (grain diameter)": 1.0, "unit of time: sqrt(d/g)": 1.0,
         "unit of velocity: sqrt(g d)": 1.0}

_CELL_TYPES = {("tri", 1): "triangle", ("tri", 2): "triangle6", ("quad", 1): "quad",
               ("quad", 2): "quad9"}
# node orders that reverse a cell's orientation (VTK's node order: vertices, edge midpoints)
_FLIP = {"triangle": [0, 2, 1], "triangle6": [0, 2, 1, 5, 4, 3],
         "quad": [0, 3, 2, 1], "quad9": [0, 3, 2, 1, 7, 6, 5, 4, 8]}


#: the solver cells of each reference mesh (:func:`solver_cells`): they do not change
#: between the writes of a run (only the points move and the fields change)
_CELLS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def solver_cells(ref):
    """``(meshio cell type, cells)`` of the solver's mesh on the output grid: each
    cell's nodes as indices of the grid points ``column * nlev + level`` (periodic:
    column ``ncol`` is ``x = L``), counter-clockwise in ``(x, z)``.  Computed once per
    reference mesh (the array is read-only)."""
    cached = _CELLS.get(ref)
    if cached is None:
        cached = _CELLS[ref] = _solver_cells(ref)
    return cached


def _nearest(grid, values):
    """Index of the nearest entry of the increasing ``grid`` for each of ``values``."""
    i = np.clip(np.searchsorted(grid, values), 1, len(grid) - 1)
    return np.where(values - grid[i - 1] <= grid[i] - values, i - 1, i)


def _solver_cells(ref):
    X = np.asarray(ref.basis.doflocs)
    xc = np.concatenate([ref.x_col, [ref.L]]) if ref.periodic else ref.x_col
    col, lev = _nearest(xc, X[0]), _nearest(ref.s_lev, X[1])
    cells = (col * ref.nlev + lev)[np.asarray(ref.basis.element_dofs)].T
    kind = _CELL_TYPES[(ref.kind, ref.degree)]
    nv = 3 if ref.kind == "tri" else 4
    x, z = xc[cells[:, :nv] // ref.nlev], ref.s_lev[cells[:, :nv] % ref.nlev]
    area = np.sum(x * np.roll(z, -1, axis=1) - np.roll(x, -1, axis=1) * z, axis=1)
    cells[area < 0] = cells[area < 0][:, _FLIP[kind]]
    cells.flags.writeable = False
    return kind, cells


def grid_fields(problem, state, cols=None):
    """Point coordinates, the solver's cells (:func:`solver_cells`) and point data on
    the dof grid (periodic: column 0 repeated at ``x = L``), and the surface line."""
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
    cells = solver_cells(ref)
    data = {
        "rho": rho,
        "velocity": np.column_stack([vx, vz, np.zeros_like(vx)]),
        "q": stress_partition(rho, problem.material),
        "delta": np.repeat(cols["delta"][idx], nl),
        "h": np.repeat(hh, nl),
        "J": np.repeat(cols["flux"][idx], nl),
    }
    line_pts = np.column_stack([xc, hh, np.zeros_like(xc)])
    lines = np.column_stack([np.arange(m - 1), np.arange(1, m)])
    z_stat = static_layer_where_moving(cols["static_layer"], cols["surface_velocity"])
    line_data = {"h": hh, "J": cols["flux"][idx], "surface_velocity": cols["surface_velocity"][idx],
                 "static_layer": z_stat[idx]}
    return pts, cells, data, line_pts, lines, line_data


def _field_data_xml(fields: dict) -> str:
    """``<FieldData>`` of one-number Float64 arrays (ASCII)."""
    from xml.sax.saxutils import quoteattr

    arrays = "".join(f'<DataArray type="Float64" Name={quoteattr(k)} NumberOfTuples="1" '
                     f'format="ascii">{float(v)!r}</DataArray>' for k, v in fields.items())
    return f"<FieldData>{arrays}</FieldData>"


def write_vtu(path, mesh, fields: dict):
    """``mesh`` (meshio) as VTU with ``fields`` as VTK field data, written whole."""
    import meshio

    with atomic_path(path) as tmp:
        meshio.write(tmp, mesh, file_format="vtu")
        text = tmp.read_text()
        tag = "<UnstructuredGrid>"
        if fields and tag in text:
            text = text.replace(tag, tag + _field_data_xml(fields), 1)
            tmp.write_text(text)


def write_pvd(path, entries, comment=""):
    """The PVD index of ``entries`` ``(time, file name)``, written whole."""
    root = ET.Element("VTKFile", type="Collection", version="0.1", byte_order="LittleEndian")
    if comment:
        root.append(ET.Comment(comment))
    coll = ET.SubElement(root, "Collection")
    for t, f in entries:
        ET.SubElement(coll, "DataSet", timestep=repr(float(t)), group="", part="0", file=f)
    with atomic_write(path, "w") as fh:
        fh.write(ET.tostring(root, encoding="unicode"))


class VTUSeries(Observer):
    """PVD/VTU writer for the fields and the surface line: the initial state,
    every ``every``-th output (0: none between), the last one, and the state a
    run stops at.  ``parameters`` (name: number) go into every file's field data
    with the time and the units; ``paraview_script``: also write
    ``open_in_paraview.py`` (:func:`write_paraview_script`) with the vertical drawn
    ``exaggeration`` times (default: :func:`vertical_exaggeration` of the first state)."""

    def __init__(self, folder, prefix="avalanche", every: int = 1, parameters=None,
                 paraview_script: bool = False, exaggeration: float | None = None):
        self.folder = Path(folder)
        self.exaggeration = exaggeration
        self.prefix = prefix
        self.every = int(every)
        self.parameters = dict(parameters or {})
        self.paraview_script = paraview_script
        self.entries: list[tuple[float, str, str]] = []

    def initial(self, run, out):
        self.write(run.problem, out.state, out.columns, getattr(run, "writer", None))

    def output(self, run, out):
        if (self.every and out.index % self.every == 0) or out.final or out.stopping:
            self.write(run.problem, out.state, out.columns, getattr(run, "writer", None))

    def state_dict(self):
        return {"vtu": [list(e) for e in self.entries]}

    def load_state(self, d, t):
        self.restore(d["vtu"])

    def write(self, problem, state, cols=None, writer=None):
        """Write the state's two VTU files and the PVD indexes (``writer``: a
        :class:`~pft_fem.avalanche.run.BackgroundWriter` that writes them later, in
        order; the series' entries are updated at once)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        k = len(self.entries)
        f2 = f"{self.prefix}_{k:05d}.vtu"
        f1 = f"{self.prefix}_surface_{k:05d}.vtu"
        entries = [*self.entries, (float(state.t), f2, f1)]
        if writer is None:
            self._write_files(problem, state, cols, entries)
        else:
            writer.submit(self._write_files, problem, state, cols, entries)
        self.entries = entries
        return self.folder / f2

    def _write_files(self, problem, state, cols, entries):
        import meshio

        _, f2, f1 = entries[-1]
        pts, cells, data, lp, lines, ld = grid_fields(problem, state, cols)
        fields = {"TimeValue": float(state.t), **self.parameters, **UNITS}
        write_vtu(self.folder / f2, meshio.Mesh(pts, [cells], point_data=data), fields)
        write_vtu(self.folder / f1, meshio.Mesh(lp, [("line", lines)], point_data=ld), fields)
        self._index(entries)
        if self.paraview_script and len(entries) == 1:
            write_paraview_script(self.folder, self.prefix, problem.ref.L,
                                  float(np.max(state.h)), self.exaggeration)

    def _comment(self, what):
        params = ", ".join(f"{k} = {v:.6g}" for k, v in self.parameters.items())
        return (f" pft_fem: {what}; times in sqrt(d/g), lengths in grain diameters d, "
                f"velocities in sqrt(g d). {params}."
                + (" open_in_paraview.py opens the series. " if self.paraview_script else " "))

    def _index(self, entries=None):
        entries = self.entries if entries is None else entries
        write_pvd(self.folder / f"{self.prefix}.pvd", [(t, f) for t, f, _ in entries],
                   self._comment("fields on the solver's mesh, deformed to z = s h(x, t)"))
        write_pvd(self.folder / f"{self.prefix}_surface.pvd",
                   [(t, f) for t, _, f in entries], self._comment("the surface z = h(x, t)"))

    def restore(self, entries):
        """Continue a series after a resume: drops the series' own files written after
        the checkpoint (named as :meth:`write` names them, ``<prefix>_NNNNN.vtu`` and
        ``<prefix>_surface_NNNNN.vtu``; another file such as a ParaView export
        ``<prefix>_my_edit.vtu`` is left alone)."""
        import re

        self.entries = [tuple(e) for e in entries]
        keep = {f for _, a, b in self.entries for f in (a, b)}
        own = re.compile(re.escape(self.prefix) + r"_(surface_)?\d{5,}\.vtu")
        for p in self.folder.glob(f"{self.prefix}_*.vtu"):
            if own.fullmatch(p.name) and p.name not in keep:
                p.unlink()
        self._index()

    @property
    def pvd(self):
        return self.folder / f"{self.prefix}.pvd"


def vertical_exaggeration(L: float, h_max: float) -> float:
    """The vertical exaggeration of the pictures of a long, thin domain (``L`` by about
    ``h_max``): drawn about 8 times longer than deep, a whole number, at least 1.  The one
    rule of ``open_in_paraview.py`` and of ``rho.png``."""
    return max(1.0, float(np.round(L / (8.0 * max(float(h_max), 1e-9)))))


_PARAVIEW = """\
# Open this folder's avalanche series in ParaView, written by pft_fem:
#   pvpython {name}          (or ParaView: View > Python Shell > Run Script)
#   PFT_SCREENSHOT=picture.png pvbatch {name}    also saves a picture of the last time
# The domain is long and thin ({L:g} grains by about {h:.3g}): the vertical is drawn
# {z:g} times exaggerated (change Z below).
# Colours: the order parameter rho (1 jammed, 0 fully fluidized); the red line is the
# surface z = h(x, t).  Times in sqrt(d/g), lengths in grain diameters d, velocities in
# sqrt(g d).
import os

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetAnimationScene,
                             GetColorTransferFunction, GetScalarBar, PVDReader, Render,
                             ResetCamera, Show)

Z = {z!r}  # vertical exaggeration
L, H = {L!r}, {h!r}  # the domain's length and (about) its depth, grains
try:
    HERE = os.path.dirname(os.path.abspath(__file__))
except NameError:  # run from the GUI's Python shell
    HERE = {folder!r}

view = GetActiveViewOrCreate("RenderView")
fields = PVDReader(registrationName="{prefix}", FileName=os.path.join(HERE, "{prefix}.pvd"))
surface = PVDReader(registrationName="{prefix}_surface",
                    FileName=os.path.join(HERE, "{prefix}_surface.pvd"))
shown = Show(fields, view)
ColorBy(shown, ("POINTS", "rho"))
GetColorTransferFunction("rho").RescaleTransferFunction(0.0, 1.0)
shown.SetScalarBarVisibility(view, True)
bar = GetScalarBar(GetColorTransferFunction("rho"), view)
bar.Title, bar.ComponentTitle, bar.RangeLabelFormat = "rho", "", "%.1f"
shown.Scale = [1.0, Z, 1.0]
line = Show(surface, view)
line.ColorArrayName = ["POINTS", ""]  # a solid colour (ColorBy(line, None) fails in 5.11)
line.AmbientColor = line.DiffuseColor = [0.85, 0.1, 0.1]
line.LineWidth = 2.0
line.Scale = [1.0, Z, 1.0]
for name in ("Translation", "Position"):  # in front of the field (the name by version)
    try:
        setattr(line, name, [0.0, 0.0, 0.1])
        break
    except AttributeError:
        pass
view.InteractionMode = "2D"
scene = GetAnimationScene()
scene.UpdateAnimationUsingDataTimeSteps()


def fit(size=None):  # the whole length in view, room for the colour bar on the right
    ResetCamera(view)
    w, h = size or view.ViewSize
    x, y, z = view.CameraFocalPoint
    view.CameraFocalPoint = [x + 0.08 * L, y, z]
    view.CameraPosition = [x + 0.08 * L, y, view.CameraPosition[2]]
    view.CameraParallelScale = max(0.62 * L * h / max(w, 1), 0.8 * Z * H)


fit()
Render(view)
if os.environ.get("PFT_SCREENSHOT"):
    from paraview.simple import SaveScreenshot

    scene.GoToLast()
    fit((1600, 500))
    SaveScreenshot(os.environ["PFT_SCREENSHOT"], view, ImageResolution=[1600, 500])
"""


def write_paraview_script(folder, prefix: str, L: float, h_max: float,
                          exaggeration: float | None = None) -> Path:
    """``open_in_paraview.py``: a pvpython script that opens the PVD series with the
    vertical exaggerated (``exaggeration``, default :func:`vertical_exaggeration`),
    coloured by rho, with the surface line drawn over it, the whole length in view; with
    the environment variable ``PFT_SCREENSHOT`` set it also saves a picture (of the last
    time) there."""
    z = float(exaggeration) if exaggeration else vertical_exaggeration(L, h_max)
    path = Path(folder) / "open_in_paraview.py"
    text = _PARAVIEW.format(name=path.name, L=float(L), h=float(h_max), z=z, prefix=prefix,
                            folder=str(Path(folder).resolve()))
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return path


class Checkpoint:
    """Checkpoint file (``.npz``): stepper state, run and observer state, metadata."""

    def __init__(self, path):
        self.path = Path(path)

    def save(self, stepper, extra: dict):
        self.write(self.data(stepper, extra))

    @staticmethod
    def data(stepper, extra: dict) -> dict:
        """The arrays :meth:`write` saves (taken now; the stepper's arrays are never
        changed in place)."""
        data = {k: np.asarray(v) for k, v in stepper.checkpoint_data().items()}
        data["extra"] = np.array(json.dumps(extra, default=float))
        return data

    def write(self, data: dict):
        save_npz(self.path, **data)

    def load(self):
        with np.load(self.path, allow_pickle=False) as z:
            d = {k: z[k] for k in z.files}
        extra = json.loads(str(d.pop("extra")))
        return d, extra

    def exists(self):
        return self.path.exists()


def _submit(run, fn, *args):
    """``fn(*args)`` on the run's background writer (at once without one)."""
    writer = getattr(run, "writer", None)
    if writer is None:
        fn(*args)
    else:
        writer.submit(fn, *args)


class Checkpointer(Observer):
    """Writes a checkpoint every ``every`` outputs and at the last one; ``meta``
    is stored with it (e.g. the hash of the case, checked on resume).  Attach it
    after the observers whose state it saves (their files, written before it by the
    run's writer, are then at least as new as the checkpoint)."""

    def __init__(self, path, every: int = 5, meta: dict | None = None):
        self.file = Checkpoint(path)
        self.every = int(every)
        self.meta = dict(meta or {})

    def output(self, run, out):
        if out.index % self.every == 0 or out.final:  # with what rebuilds the stepper's
            # kept factorization: a resumed run is identical to the uninterrupted one
            _submit(run, self.file.write,
                    self.file.data(run.stepper, {**self.meta, **run.checkpoint_state()}))


class TimeSeriesWriter(Observer):
    """``timeseries.csv``: the tracker's snapshots.  Each output appends its new rows
    (one write of whole lines, then ``fsync``: a killed run leaves whole lines); the
    first output and a resumed run write the file whole."""

    def __init__(self, path):
        self.path = Path(path)
        self._rows = None  # the rows in the file (None: write it whole next)

    def _update(self, run):
        snaps = run.tracker.snapshots
        if self._rows is None or self._rows > len(snaps):
            rows = run.tracker.rows()
            if rows:
                _submit(run, write_timeseries, self.path, rows)
                self._rows = len(rows)
        elif len(snaps) > self._rows:
            rows = run.tracker.rows(self._rows)
            _submit(run, append_timeseries, self.path, rows)
            self._rows = len(snaps)

    def output(self, run, out):
        self._update(run)

    def finish(self, run, outcome):
        self._update(run)

    def load_state(self, d, t):
        self._rows = None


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
        _submit(run, self._save, self.x, dict(self.meta),
                {k: list(v) for k, v in self.data.items()})

    def finish(self, run, outcome):
        self.x = run.problem.ref.x_col
        self.meta = {"periodic": run.problem.ref.periodic, "L": run.problem.ref.L}
        self.save()

    def save(self):
        self._save(self.x, self.meta, self.data)

    def _save(self, x, meta, data):
        save_npz(self.path, x=x, **meta, **{k: np.asarray(v) for k, v in data.items()})

    def load_state(self, d, t):
        if self.path.exists():
            with np.load(self.path) as z:
                keep = z["t"] <= t + 1e-9
                self.data = {k: list(z[k][keep]) for k in self.data}


class LogWriter(Observer):
    """``run.log``: the run's decisions (:class:`~pft_fem.avalanche.run.AvalancheRun`),
    its new lines appended at every output (one write, then ``fsync``), so that a
    killed run leaves its log; written whole at the first output, after a resume and
    at the end."""

    def __init__(self, path):
        self.path = Path(path)
        self._lines = None  # the lines in the file (None: write it whole next)

    def _write(self, run, whole=False):
        lines = run.outcome.log
        n = self._lines
        if whole or n is None or n > len(lines):
            _submit(run, _write_text, self.path, "\n".join(lines) + ("\n" if lines else ""))
        elif len(lines) > n:
            _submit(run, _append_text, self.path, "\n".join(lines[n:]) + "\n")
        self._lines = len(lines)

    def output(self, run, out):
        self._write(run)

    def finish(self, run, outcome):
        self._write(run, whole=True)

    def load_state(self, d, t):
        self._lines = None


def _write_text(path, text):
    with atomic_write(path, "w") as fh:
        fh.write(text)


def _append_text(path, text, header=""):
    """Append ``text`` to ``path`` with one write, then ``fsync`` (a killed run leaves
    the file as before or with the whole text); ``header`` goes first into a file that
    is missing or empty."""
    record(path)
    fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, file_mode())
    try:
        data = ((header if os.fstat(fd).st_size == 0 else "") + text).encode("utf-8")
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except OSError as e:
        raise OutputError(describe_os_error(e, path), e.errno) from e
    finally:
        os.close(fd)


class FinalState(Observer):
    """``final_state.npz`` (t, rho, h) when the run ends."""

    def __init__(self, path):
        self.path = Path(path)

    def finish(self, run, outcome):
        s = run.stepper.state
        from ..travelling.wavefile import save_state

        save_state(self.path, s.t, s.rho, s.h)


def _csv_lines(rows, cols, header=False) -> str:
    import csv
    import io

    buf = io.StringIO(newline="")
    w = csv.writer(buf)
    if header:
        w.writerow(cols)
    for r in rows:
        w.writerow([f"{r[c]:.10g}" if isinstance(r[c], float) else r[c] for c in cols])
    return buf.getvalue()


def write_timeseries(path, rows, extra_columns=None):
    if not rows:
        return path
    with atomic_write(path, "w", newline="") as fh:
        fh.write(_csv_lines(rows, list(rows[0]), header=True))
    return path


def append_timeseries(path, rows):
    """Append ``rows`` (the columns of the file's header, in its order) to the CSV file
    ``path`` as whole lines (one write, then ``fsync``)."""
    if rows:
        cols = list(rows[0])
        _append_text(path, _csv_lines(rows, cols), header=_csv_lines([], cols, header=True))
    return path
