"""Scene "mesh"'s object from the caller's triangles: checks, convex pieces, their cache."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from server.drivers.sim import mesh
from server.errors import InvalidInputError

SIDE_M = 0.05
# A right tetrahedron with legs of SIDE_M along x, y and z, faces outward.
VERTICES = [[0.0, 0.0, 0.0], [SIDE_M, 0.0, 0.0], [0.0, SIDE_M, 0.0], [0.0, 0.0, SIDE_M]]
FACES = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]


def test_a_convex_mesh_stays_one_hull_weighed_by_its_volume() -> None:
    asset = mesh.mesh_asset(VERTICES, FACES)
    assert asset.name == "mesh"
    (piece,) = asset.collision
    assert piece.volume_m3 == pytest.approx(SIDE_M**3 / 6, rel=1e-9)
    assert asset.density_kg_m3 == mesh.DEFAULT_DENSITY_KG_M3
    heavy = mesh.mesh_asset(VERTICES, FACES, mass_kg=0.1)
    assert heavy.density_kg_m3 == pytest.approx(0.1 / (SIDE_M**3 / 6), rel=1e-9)


def test_an_inside_out_mesh_is_turned_outward_keeping_its_vertices() -> None:
    inward = [f[::-1] for f in FACES]
    checked = mesh.check_mesh(VERTICES, inward)
    assert checked.volume_m3 == pytest.approx(SIDE_M**3 / 6, rel=1e-12)
    np.testing.assert_array_equal(checked.vertices, VERTICES)
    np.testing.assert_array_equal(checked.faces, FACES)


def test_the_pieces_come_back_from_the_disk_cache(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    shifted = (np.array(VERTICES) + [0.01, 0.02, 0.0]).tolist()  # a mesh of its own
    checked = mesh.check_mesh(shifted, FACES)
    first = mesh.convex_pieces(checked, tmp_path)
    assert (tmp_path / f"{mesh.mesh_key(checked)}.npz").is_file()
    mesh._cache.clear()  # a new process: only the disk knows it

    def no_decomposition(_: object) -> None:
        raise AssertionError("decomposed again instead of reading the cache")

    monkeypatch.setattr(mesh, "decompose", no_decomposition)
    again = mesh.convex_pieces(checked, tmp_path)
    assert len(again) == len(first)
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a.vertices, b.vertices)
        np.testing.assert_array_equal(a.faces, b.faces)


def test_a_mesh_key_changes_with_any_vertex() -> None:
    a = mesh.check_mesh(VERTICES, FACES)
    moved = [list(v) for v in VERTICES]
    moved[3][2] += 1e-9
    assert mesh.mesh_key(a) == mesh.mesh_key(mesh.check_mesh(VERTICES, FACES))
    assert mesh.mesh_key(a) != mesh.mesh_key(mesh.check_mesh(moved, FACES))


@pytest.mark.parametrize(
    ("vertices", "faces", "message"),
    [
        ([[0, 0]], FACES, "mesh.vertices: must be a list of [x, y, z] numbers"),
        (VERTICES, FACES[:3], "at least 4 of each"),
        (VERTICES, [[0, 1, 2.5], *FACES[1:]], "integer indices"),
    ],
)
def test_malformed_meshes_are_invalid_input(vertices: object, faces: object, message: str) -> None:
    with pytest.raises(InvalidInputError) as exc:
        mesh.check_mesh(vertices, faces)
    assert message in exc.value.message
