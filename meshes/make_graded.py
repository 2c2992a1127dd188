"""Write the reference-domain meshes shipped in meshes/ (run from the repository root).

    python meshes/make_graded.py

``graded_tri_200x30.vtu``: 200 x 30 triangles on the unit reference square
(x is scaled to the case's L on reading), levels s_k = (k/30)^1.5, finer
towards the bed where the order parameter varies fastest.
"""

from pathlib import Path

import meshio
import numpy as np
import skfem as fem


def graded(nx, nz, power):
    xs = np.linspace(0.0, 1.0, nx + 1)
    ss = np.linspace(0.0, 1.0, nz + 1) ** power
    m = fem.MeshTri.init_tensor(xs, ss)
    return meshio.Mesh(np.column_stack([m.p.T, np.zeros(m.p.shape[1])]), [("triangle", m.t.T)])


if __name__ == "__main__":
    here = Path(__file__).resolve().parent
    meshio.write(here / "graded_tri_200x30.vtu", graded(200, 30, 1.5))
