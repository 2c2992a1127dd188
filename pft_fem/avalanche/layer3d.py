r"""What a 3-D avalanche run starts from, measures and writes: the bump made finite
across the slope, the centreline front, the lateral half-width, the front line, and the
VTU files of the layer and of its surface.

Measures (:func:`layer_snapshot`), with ``y = 0`` the centreline (the symmetry plane of a
half domain; on a plane periodic across the slope the bump is centred on ``y = 0``):

* ``x_front``: the centreline's front in the lab frame, where ``h`` falls to
  ``h_bed + threshold`` ahead of its highest column
  (:func:`~pft_fem.avalanche.frame.front_position`), and ``front_line`` the same along
  every row of columns (NaN where a row carries no wave);
* ``h_max`` (anywhere) and ``h_max_centreline``;
* ``mass`` :math:`\iint h`, and ``excess_mass`` :math:`\iint (h - h_{bed})`;
* ``half_width``: the distance from the centreline at which the largest excess
  :math:`\max_x (h - h_{bed})` of a row falls to half the centreline's (linear between
  rows; NaN if it does not fall so far within the domain).
"""

from __future__ import annotations

import math

import numpy as np

from ..params import ParameterError
from .frame import front_position
from .initial import bump_profile, initial_rho

__all__ = ["initial_state3d", "layer_snapshot", "transverse_distance", "write_layer_vtu",
           "write_layer_paraview_script", "SNAPSHOT_COLUMNS", "row_front", "twin_run"]

#: the scalar measures of :func:`layer_snapshot`, in ``timeseries.csv``'s order
SNAPSHOT_COLUMNS = ("t", "x_front", "h_max", "h_max_centreline", "mass", "excess_mass",
                    "half_width", "frame_position", "frame_speed")


def transverse_distance(ref):
    """The distance of each row of columns from the centreline ``y = 0`` (periodic
    across the slope: from the nearer of ``y = 0`` and ``y = L_y``)."""
    y = np.asarray(ref.y_col, float)
    return np.minimum(y, ref.Ly - y) if ref.periodic_y else y


def initial_state3d(problem, h_bed: float, height: float, width: float, center, shape: str,
                    half_width: float, rho: str = "profile", t0: float = 0.0):
    """The bed plus the bump of :func:`~pft_fem.avalanche.initial.initial_state`, its
    height times :math:`\\exp(-(y / \\mathrm{half\\_width})^2)` across the slope
    (``inf``: uniform), with the same choice of ``rho`` (steady profiles of each
    column's depth, those under the bump only, or jammed)."""
    from .problem import AvalancheState

    ref = problem.ref
    if not half_width > 0:
        raise ParameterError(f"half_width = {half_width!r} must be > 0 (inf: uniform)")
    center = 0.25 * ref.L if center is None else float(center)
    along = bump_profile(ref.x_col, ref.L, h_bed, height, width, center, shape, ref.periodic_x)
    across = (np.ones(ref.ncy) if math.isinf(half_width)
              else np.exp(-(transverse_distance(ref) / half_width) ** 2))
    h = h_bed + np.outer(along - h_bed, across).ravel()  # columns ix * ncy + iy
    return AvalancheState(t0, initial_rho(problem, h, h_bed, height, rho).ravel(), h)


def row_front(ref, row, h_bed, threshold, previous):
    """The front of one row of columns; on a periodic domain searched over a whole period
    ahead of the highest column and unwrapped to the multiple of ``L`` nearest
    ``previous`` (the row's front at the last output, NaN: none)."""
    if not ref.periodic_x:
        return front_position(ref.x_col, row, h_bed, threshold)
    n, ip = len(row), int(np.argmax(row))
    idx = (ip + np.arange(n)) % n
    x = ref.x_col[idx] + ref.L * ((ip + np.arange(n)) >= n)
    xf = front_position(x, row[idx], h_bed, threshold)
    if math.isfinite(xf) and previous is not None and math.isfinite(previous):
        xf += ref.L * round((previous - xf) / ref.L)
    return xf


def layer_snapshot(problem, state, h_bed: float, threshold: float, frame_position=0.0,
                   frame_speed=0.0, previous=None) -> dict:
    """The measures of the module docstring at ``state`` (lab frame: the frame has moved
    ``frame_position`` down the slope); ``previous``: the last snapshot, whose front line
    unwraps this one's on a domain periodic along the slope."""
    ref = problem.ref
    H = np.asarray(state.h).reshape(ref.ncx, ref.ncy)
    last = (np.full(ref.ncy, np.nan) if previous is None
            else np.asarray(previous["front_line"]) - frame_position)
    line = np.array([row_front(ref, H[:, j], h_bed, threshold, last[j])
                     for j in range(ref.ncy)])
    excess = np.max(H, axis=0) - h_bed
    dist = transverse_distance(ref)
    order = np.argsort(dist, kind="stable")
    d, e = dist[order], excess[order]
    half = math.nan
    if e[0] > 0:
        below = np.nonzero(e <= 0.5 * e[0])[0]
        if below.size:
            j = int(below[0])
            f = (e[j - 1] - 0.5 * e[0]) / (e[j - 1] - e[j]) if e[j - 1] != e[j] else 0.0
            half = float(d[j - 1] + f * (d[j] - d[j - 1]))
    mass = problem.mass(state.h)
    return {"t": float(state.t), "x_front": float(line[0] + frame_position),
            "h_max": float(H.max()), "h_max_centreline": float(H[:, 0].max()),
            "mass": mass, "excess_mass": mass - h_bed * ref.area, "half_width": half,
            "frame_position": float(frame_position), "frame_speed": float(frame_speed),
            "front_line": line + frame_position}


def _vertex_values(basis, dof_map, values):
    """``values`` of the reduced unknowns at the mesh's vertices."""
    return np.asarray(values)[dof_map[np.asarray(basis.nodal_dofs)[0]]]


def write_layer_vtu(folder, stem: str, problem, state, frame_position: float,
                    fields: dict) -> tuple[str, str]:
    """``<stem>.vtu`` (the layer's hexahedra, deformed to ``z = s h``, lab ``x``) with
    point data ``rho``, ``q``, ``h`` and ``horizontal_velocity`` (``v_x, v_y, 0``), and
    ``<stem>_surface.vtu`` (the surface ``z = h``) with ``h``, ``excess`` (over the
    bed of ``fields['h_bed [d]']`` if given) and ``flux`` (``J_x, J_y, 0``); both written
    whole, with ``fields`` as field data.  The vertices of the cells only (a Q2 field is
    written at its vertices).  Returns the two file names."""
    from skfem.io.meshio import to_meshio

    from ..laws import stress_partition
    from .observers import write_vtu

    ref = problem.ref
    h = np.asarray(state.h)
    Q, Psi, Ihat = problem.column_integrals(state.rho)
    sx, sy, _ = problem.recovered_slope(h)
    vx, vy, *_ = problem.velocity_dofs(Q, Psi, h, sx, sy)
    vol = to_meshio(ref.mesh)
    col_v = _vertex_values(ref.basis, ref.dof_map, ref.col)
    pts = np.asarray(ref.mesh.p, float).T.copy()
    pts[:, 2] = pts[:, 2] * h[col_v]
    pts[:, 0] += frame_position
    vol.points = pts
    rho_v = _vertex_values(ref.basis, ref.dof_map, state.rho)
    zero = np.zeros(len(pts))
    vol.point_data = {
        "rho": rho_v, "q": stress_partition(rho_v, problem.material), "h": h[col_v],
        "horizontal_velocity": np.column_stack([_vertex_values(ref.basis, ref.dof_map, vx),
                                                _vertex_values(ref.basis, ref.dof_map, vy),
                                                zero])}
    surf = to_meshio(ref.bed_mesh)
    cb = ref.bed_map[np.asarray(ref.bed_basis.nodal_dofs)[0]]
    sp_ = np.asarray(ref.bed_mesh.p, float).T
    K = problem.k * Ihat * np.maximum(h, 0.0) ** 2.5
    surf.points = np.column_stack([sp_[:, 0] + frame_position, sp_[:, 1], h[cb]])
    h_bed = fields.get("h_bed [d]", 0.0)
    surf.point_data = {"h": h[cb], "excess": h[cb] - h_bed,
                       "flux": np.column_stack([(K * sx)[cb], (K * sy)[cb],
                                                np.zeros(len(cb))])}
    names = (f"{stem}.vtu", f"{stem}_surface.vtu")
    write_vtu(folder / names[0], vol, fields)
    write_vtu(folder / names[1], surf, fields)
    return names


_PARAVIEW3D = """\
# Open this folder's 3-D avalanche series in ParaView, written by pft_fem:
#   pvpython {name}          (or ParaView: View > Python Shell > Run Script)
#   PFT_SCREENSHOT=picture.png pvbatch {name}    also saves a picture of the last time
# The surface z = h(x, y, t) of the layer ({L:g} by {W:g} grains, about {h:.3g} deep),
# coloured by its height above the bed, the vertical drawn {z:g} times exaggerated
# (change Z below); the layer's field rho is in layer.pvd (hidden: click its eye).
# x is down the slope in the lab frame; lengths in grains d, times in sqrt(d/g).
import os

from paraview.simple import (ColorBy, GetActiveViewOrCreate, GetAnimationScene,
                             GetColorTransferFunction, Hide, PVDReader, Render,
                             ResetCamera, Show)

Z = {z!r}  # vertical exaggeration
try:
    HERE = os.path.dirname(os.path.abspath(__file__))
except NameError:  # run from the GUI's Python shell
    HERE = {folder!r}

view = GetActiveViewOrCreate("RenderView")
layer = PVDReader(registrationName="layer", FileName=os.path.join(HERE, "layer.pvd"))
surface = PVDReader(registrationName="layer_surface",
                    FileName=os.path.join(HERE, "layer_surface.pvd"))
inside = Show(layer, view)
ColorBy(inside, ("POINTS", "rho"))
inside.Scale = [1.0, 1.0, Z]
Hide(layer, view)
shown = Show(surface, view)
ColorBy(shown, ("POINTS", "excess"))
shown.Scale = [1.0, 1.0, Z]
shown.SetScalarBarVisibility(view, True)
scene = GetAnimationScene()
scene.UpdateAnimationUsingDataTimeSteps()


def look():  # from above, behind the avalanche and to its side
    ResetCamera(view)
    x, y, z = view.CameraFocalPoint
    view.CameraPosition = [x - 0.9 * {L!r}, y - 0.9 * {W!r} - 0.5 * {L!r}, z + 0.6 * {L!r}]
    view.CameraViewUp = [0.0, 0.0, 1.0]
    ResetCamera(view)
    view.GetActiveCamera().Dolly(1.7)  # closer than the bounding sphere's fit


look()
Render(view)
if os.environ.get("PFT_SCREENSHOT"):
    from paraview.simple import SaveScreenshot

    scene.GoToLast()
    GetColorTransferFunction("excess").RescaleTransferFunction(0.0, {excess!r})
    look()
    SaveScreenshot(os.environ["PFT_SCREENSHOT"], view, ImageResolution=[1400, 700])
"""


def write_layer_paraview_script(folder, L: float, W: float, h_max: float, excess: float):
    """``open_in_paraview.py`` of a 3-D run: the surface series coloured by its height
    above the bed (``excess``: the top of the colour scale), the vertical exaggerated so
    that the layer shows, the field of rho loaded and hidden; with ``PFT_SCREENSHOT`` set
    it saves a picture of the last time there."""
    from pathlib import Path

    from ..io import atomic_write

    z = max(1.0, float(np.round(0.1 * max(L, W) / max(float(h_max), 1e-9))))
    path = Path(folder) / "open_in_paraview.py"
    text = _PARAVIEW3D.format(name=path.name, L=float(L), W=float(W), h=float(h_max), z=z,
                              excess=max(float(excess), 1e-6),
                              folder=str(Path(folder).resolve()))
    with atomic_write(path, "w") as fh:
        fh.write(text)
    return path


def twin_run(stepper, ref3d, times, h_bed: float, threshold: float) -> dict:
    """The 2-D twin of a 3-D run: ``stepper`` (a 2-D :class:`TimeStepper` on the 3-D
    mesh's columns and levels, started from the centreline's bump) advanced through
    ``times``; ``{"t", "h"`` (at the columns, one row per time)``, "frame_position",
    "x_front"`` (lab frame, unwrapped as the 3-D centreline's)``}``."""
    out = {"t": [], "h": [], "frame_position": [], "x_front": []}
    previous = None
    for t in times:
        if t > stepper.t + 1e-12:
            for _ in stepper.advance(t):
                pass
        h = np.array(stepper.state.h, dtype=float)
        fp = float(stepper.frame_position)
        xf = row_front(ref3d, h, h_bed, threshold,
                       None if previous is None else previous - fp) + fp
        previous = xf if math.isfinite(xf) else previous
        for k, v in (("t", float(stepper.t)), ("h", h), ("frame_position", fp),
                     ("x_front", xf)):
            out[k].append(v)
    return {k: np.array(v) for k, v in out.items()}
