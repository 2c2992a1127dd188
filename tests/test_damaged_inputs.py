"""Input files that read but are damaged or incomplete: a mesh whose cells repeat or
leave a hole (it would run to different numbers), a mesh file that includes another
(the included file's contents enter the digest resume and the sweep cache compare)."""

from pathlib import Path

import meshio
import numpy as np
import pytest

from pft_fem.app.inputs import file_digests
from pft_fem.avalanche.mesh import MeshError, load_reference_mesh

MESH = Path(__file__).resolve().parents[1] / "meshes" / "graded_tri_200x30.vtu"


@pytest.fixture(scope="module")
def triangles():
    mio = meshio.read(MESH)
    return mio.points, mio.cells_dict["triangle"]


@pytest.mark.parametrize("change, message", [
    (lambda t: np.r_[t, t[:3]], "3 cell.s. repeated"),
    (lambda t: np.r_[t, t[:1, ::-1]], "1 cell.s. repeated"),  # the same cell, other order
    (lambda t: t[1:], "an inner edge of a single cell near .*: the cells leave a hole"),
    # a hole and an overlap of the same area (the areas' sum unchanged): the edges tell
    (lambda t: np.r_[t[1:], [[t[0, 0], t[0, 1], t[1, 2]]]], "overlap|repeated|single cell"),
    (lambda t: np.r_[t, [[t[0, 0], t[0, 1], t[5, 2]]]], "overlap|repeated|zero area"),
])
def test_a_mesh_whose_cells_do_not_cover_the_domain_once_is_refused(tmp_path, triangles,
                                                                    change, message):
    pts, tri = triangles
    meshio.write(tmp_path / "m.vtu", meshio.Mesh(pts, [("triangle", change(tri))]))
    with pytest.raises(MeshError, match=message):
        load_reference_mesh(tmp_path / "m.vtu", 400.0)


def test_the_intact_mesh_and_its_cells_reordered_load(tmp_path, triangles):
    pts, tri = triangles
    a = load_reference_mesh(MESH, 400.0)
    meshio.write(tmp_path / "m.vtu", meshio.Mesh(pts, [("triangle", tri[::-1, ::-1])]))
    b = load_reference_mesh(tmp_path / "m.vtu", 400.0)
    assert a.N == b.N and np.allclose(np.sort(a.x_col), np.sort(b.x_col))


@pytest.mark.parametrize("name, text, part, part_name", [
    ("m.inp", "*HEADING\nx\n*INCLUDE,INPUT=part.inp\n", "*NODE\n1, 0.0, 0.0\n", "part.inp"),
    ("m.xdmf", '<DataItem Format="HDF" Dimensions="3">data.h5:/mesh/points</DataItem>\n',
     "1", "data.h5"),
    ("m.pvtu", '<Piece Source="piece_0.vtu"/>\n', "x", "piece_0.vtu"),
])
def test_the_files_a_mesh_file_includes_enter_its_digest(tmp_path, name, text, part,
                                                         part_name):
    (tmp_path / name).write_text(text)
    (tmp_path / part_name).write_text(part)
    before = file_digests({"mesh": name}, tmp_path)
    assert before == file_digests({"mesh": name}, tmp_path)  # the same contents
    (tmp_path / part_name).write_text(part + "2")
    after = file_digests({"mesh": name}, tmp_path)
    assert set(before) == set(after) == {name} and before[name] != after[name]


def test_a_mesh_file_over_the_cell_limit_is_refused_before_it_is_built(capsys):
    from pft_fem.app.builder import MAX_ELEMENTS

    with pytest.raises(MeshError, match="12,000 cells, more than the limit of 11,999"):
        load_reference_mesh(MESH, 400.0, max_cells=11_999)
    assert load_reference_mesh(MESH, 400.0, max_cells=12_000).N > 0
    assert MAX_ELEMENTS == 200_000  # the guide's figure (docs/guide/case_files.md)


def test_an_include_chain_of_any_depth_and_a_cycle(tmp_path):
    names = [f"c{i}.inp" for i in range(8)]
    for a, b in zip(names, names[1:]):
        (tmp_path / a).write_text(f"*INCLUDE,INPUT={b}\n")
    (tmp_path / names[-1]).write_text("*NODE\n1, 0.0, 0.0\n")
    before = file_digests({"mesh": names[0]}, tmp_path)[names[0]]
    (tmp_path / names[-1]).write_text("*NODE\n1, 0.0, 1.0\n")  # seven includes down
    assert file_digests({"mesh": names[0]}, tmp_path)[names[0]] != before
    (tmp_path / names[-1]).write_text(f"*INCLUDE,INPUT={names[0]}\n")  # a cycle: it ends
    assert file_digests({"mesh": names[0]}, tmp_path)[names[0]]
