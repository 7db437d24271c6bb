"""Scene "mesh" (any object from the caller's triangles) and the profile switch of
`POST /api/sim/reset`: the mesh round-trips through the truth, rests on the floor, is cut into
convex pieces; bad meshes get a 422 naming the problem, big bodies a 413."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import mujoco
import numpy as np
import numpy.typing as npt
import pytest

from server.api.routes.sim import MAX_BODY_BYTES, MESH_CACHE_DIR
from server.drivers.sim.mesh import DEFAULT_DENSITY_KG_M3, check_mesh, mesh_asset, mesh_key

from .live import Console


def _closed_revolution(profile: list[tuple[float, float]], around: int) -> tuple[list, list]:
    """A closed surface of revolution about z from a meridian (r, z) that starts and ends on
    the axis, faces outward."""
    inner = np.array(profile[1:-1], dtype=np.float64)
    a = 2.0 * math.pi * np.arange(around) / around
    rings = np.stack(
        [np.column_stack([r * np.cos(a), r * np.sin(a), np.full(around, z)]) for r, z in inner]
    )
    k = len(inner)
    v = np.vstack([[0.0, 0.0, profile[0][1]], rings.reshape(-1, 3), [0.0, 0.0, profile[-1][1]]])
    return v, _ring_faces(k, around)


def _ring_faces(k: int, n: int) -> npt.NDArray[np.int64]:
    """Faces joining pole 0, k rings of n vertices (1 .. k n) and pole k n + 1."""
    idx = 1 + np.arange(k * n).reshape(k, n)
    nxt = np.roll(idx, -1, axis=1)
    last = k * n + 1
    a, b, c, d = idx[:-1], nxt[:-1], nxt[1:], idx[1:]
    return np.vstack(
        [
            np.column_stack([np.zeros(n, dtype=np.int64), nxt[0], idx[0]]),
            np.stack([a, b, c], -1).reshape(-1, 3),
            np.stack([a, c, d], -1).reshape(-1, 3),
            np.column_stack([np.full(n, last), idx[-1], nxt[-1]]),
        ]
    )


def _outward(v: npt.NDArray[np.float64], f: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    a, b, c = (v[f[:, i]] for i in range(3))
    return f if np.einsum("ij,ij->i", a, np.cross(b, c)).sum() > 0 else f[:, ::-1]


def mug() -> tuple[list[list[float]], list[list[int]]]:
    """A mug: a cup 8 cm across and 9 cm tall (4 mm wall, 6 mm base), open at the top, with a
    tube handle on its +x side; its origin 3 cm below its base (it must be laid on its
    bottom, not its origin)."""
    radius, inner, height, base = 0.04, 0.036, 0.09, 0.006
    cup_v, cup_f = _closed_revolution(
        [(0.0, 0.0), (radius, 0.0), (radius, height), (inner, height), (inner, base), (0.0, base)],
        16,
    )
    cup_f = _outward(cup_v, cup_f)
    # Handle: a tube along a half circle in the x-z plane, its ends inside the wall.
    t = np.linspace(-0.45 * math.pi, 0.45 * math.pi, 9)
    centre = np.column_stack(
        [radius - 0.004 + 0.028 * np.cos(t), np.zeros_like(t), height / 2 + 0.028 * np.sin(t)]
    )
    tangent = np.gradient(centre, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    normal = np.cross([0.0, 1.0, 0.0], tangent)
    binormal = np.cross(tangent, normal)
    a = 2.0 * math.pi * np.arange(6) / 6
    rings = centre[:, None] + 0.006 * (
        np.cos(a)[None, :, None] * normal[:, None] + np.sin(a)[None, :, None] * binormal[:, None]
    )
    handle_v = np.vstack([centre[0], rings.reshape(-1, 3), centre[-1]])
    handle_f = _outward(handle_v, _ring_faces(len(t), 6))
    v = np.vstack([cup_v, handle_v]) + [0.0, 0.0, 0.03]
    f = np.vstack([cup_f, handle_f + len(cup_v)])
    return v.tolist(), f.tolist()


def tetrahedron(side_m: float) -> tuple[list[list[float]], list[list[int]]]:
    s = side_m
    return [[0, 0, 0], [s, 0, 0], [0, s, 0], [0, 0, s]], [
        [0, 2, 1],
        [0, 1, 3],
        [0, 3, 2],
        [1, 2, 3],
    ]


def _rotation(quat_wxyz: list[float]) -> npt.NDArray[np.float64]:
    R = np.zeros(9)
    mujoco.mju_quat2Mat(R, np.asarray(quat_wxyz, dtype=np.float64))
    return R.reshape(3, 3)


@pytest.fixture
def ideal_after(api: httpx.Client) -> Iterator[None]:
    """The session's console back to the ideal profile and a built-in scene afterwards."""
    yield
    r = api.post("/api/sim/reset", json={"seed": 0, "scene": "amphora", "realism": "ideal"})
    assert r.status_code == 200, r.text


def test_a_concave_mesh_round_trips_through_the_truth_resting_on_the_floor(
    api: httpx.Client, console: Console, ideal_after: None
) -> None:
    vertices, faces = mug()
    t0 = time.monotonic()
    r = api.post(
        "/api/sim/reset",
        json={"seed": 4, "scene": "mesh", "mesh": {"vertices": vertices, "faces": faces}},
        timeout=60.0,
    )
    elapsed_s = time.monotonic() - t0
    assert r.status_code == 200, r.text
    assert r.json() == {"seed": 4, "scene": "mesh"}

    truth = api.get("/api/sim/truth").json()
    (obj,) = truth["objects"]
    assert obj["name"] == "mesh"
    # The truth's surface is the given one, under the pose it reports.
    R, p = _rotation(obj["quaternion_wxyz"]), np.array(obj["position"])
    expected = np.array(vertices) @ R.T + p
    np.testing.assert_allclose(np.array(obj["mesh"]["vertices"]), expected, rtol=0, atol=1e-6)
    assert obj["mesh"]["faces"] == faces
    # It stands on its base (given z up), its lowest point on the floor, not its origin.
    assert R[2, 2] > math.cos(math.radians(3.0))
    lowest = float(expected[:, 2].min())
    assert abs(lowest - truth["floor_z"]) < 1.5e-3, f"lowest point {lowest:+.4f} m"
    assert p[2] < lowest - 0.025
    # Under the camera: the object's centre projects into the frame.
    T_wc = np.array(truth["T_world_camera"])
    c = np.linalg.inv(T_wc) @ np.append(expected.mean(axis=0), 1.0)
    cam = api.get("/api/camera").json()
    u, v = cam["fx"] * c[0] / c[2] + cam["cx"], cam["fy"] * c[1] / c[2] + cam["cy"]
    assert 0 <= u < cam["width"] and 0 <= v < cam["height"], (u, v)

    # The sim says it runs scene "mesh"; the scenes it offers are the built-in ones.
    sim = api.get("/api/ui").json()["sim"]
    assert sim["scene"] == "mesh" and sim["seed"] == 4
    assert "mesh" not in sim["scenes"] and "amphora" in sim["scenes"]

    # Default mass: 1,500 kg/m^3 over the pieces' volume, as MuJoCo weighs them.
    model = console.driver.model
    asset = mesh_asset(vertices, faces)  # the same decomposition, from the cache
    volume_m3 = sum(piece.volume_m3 for piece in asset.collision)
    mass = float(model.body_mass[model.body("object").id])
    assert mass == pytest.approx(DEFAULT_DENSITY_KG_M3 * volume_m3, rel=1e-6)

    # Another seed: the same mesh at another yaw (and from the cache, at once).
    t0 = time.monotonic()
    r = api.post(
        "/api/sim/reset",
        json={
            "seed": 5,
            "scene": "mesh",
            "mesh": {"vertices": vertices, "faces": faces},
            "mass_kg": 0.9,
        },
    )
    assert r.status_code == 200, r.text
    assert r.json() == {"seed": 5, "scene": "mesh", "mass_kg": 0.9}
    assert time.monotonic() - t0 < elapsed_s
    other = api.get("/api/sim/truth").json()["objects"][0]
    R5 = _rotation(other["quaternion_wxyz"])
    yaw4, yaw5 = math.atan2(R[1, 0], R[0, 0]), math.atan2(R5[1, 0], R5[0, 0])
    assert abs(yaw4 - yaw5) > math.radians(1.0)
    model = console.driver.model
    assert float(model.body_mass[model.body("object").id]) == pytest.approx(0.9, rel=1e-6)


def test_the_decomposition_cuts_the_mug_into_hulls_that_keep_its_cavity(
    console: Console,
) -> None:
    vertices, faces = mug()
    asset = mesh_asset(vertices, faces)  # decomposed by the test above: from the cache
    assert 1 < len(asset.collision) <= 16
    v = np.array(vertices)
    for piece in asset.collision:
        assert piece.volume_m3 > 0.0
        # Hull vertices lie on the surface: inside the mesh's box, never outside it.
        assert np.all(piece.vertices >= v.min(axis=0) - 1e-9)
        assert np.all(piece.vertices <= v.max(axis=0) + 1e-9)
    hull_volume = sum(piece.volume_m3 for piece in asset.collision)
    cup_m3 = math.pi * 0.04**2 * 0.09  # the cup filled up to its rim
    assert asset.visual.volume_m3 < hull_volume < 0.6 * cup_m3, "the cavity is filled"
    # Kept on disk under the data dir, by the mesh's hash.
    key = mesh_key(check_mesh(vertices, faces))
    data_dir = Path(console.app.state.console.config.server.data_dir)
    assert (data_dir / MESH_CACHE_DIR / f"{key}.npz").is_file()


def test_realism_switches_through_reset_and_holds_until_switched_again(
    api: httpx.Client, ideal_after: None
) -> None:
    def mount_error() -> dict[str, list[float]]:
        return api.get("/api/sim/truth").json()["laser_mount_error"]

    zeros = {"rotation_deg": [0.0, 0.0, 0.0], "offset_m": [0.0, 0.0, 0.0]}
    r = api.post("/api/sim/reset", json={"seed": 2, "scene": "urchin", "realism": "ideal"})
    assert r.json() == {"seed": 2, "scene": "urchin", "realism": "ideal"}
    assert mount_error() == zeros
    r = api.post("/api/sim/reset", json={"seed": 2, "scene": "urchin", "realism": "dive"})
    assert r.status_code == 200, r.text
    dive = mount_error()
    assert dive != zeros
    # Without `realism` the profile holds.
    assert api.post("/api/sim/reset", json={"seed": 2, "scene": "urchin"}).status_code == 200
    assert mount_error() == dive
    assert (
        api.post(
            "/api/sim/reset", json={"seed": 2, "scene": "urchin", "realism": "ideal"}
        ).status_code
        == 200
    )
    assert mount_error() == zeros


def _error(r: httpx.Response, status: int) -> dict[str, str]:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"} and set(body["error"]) == {"code", "message"}
    return body["error"]


def test_a_body_over_4_mib_is_413_declared_or_streamed(
    api: httpx.Client, ideal_after: None
) -> None:
    vertices, faces = tetrahedron(0.05)
    body = {"seed": 1, "scene": "mesh", "mesh": {"vertices": vertices, "faces": faces}}
    text = httpx.Request("POST", "/", json=body).content.decode()
    padded = text[:-1] + " " * (MAX_BODY_BYTES - len(text) + 1) + "}"  # valid JSON, 1 B over
    assert len(padded.encode()) == MAX_BODY_BYTES + 1
    headers = {"Content-Type": "application/json"}
    error = _error(api.post("/api/sim/reset", content=padded.encode(), headers=headers), 413)
    assert error["code"] == "payload_too_large"
    assert "4 MiB" in error["message"]

    def chunks() -> Iterator[bytes]:  # no Content-Length: chunked transfer
        data = padded.encode()
        for i in range(0, len(data), 65536):
            yield data[i : i + 65536]

    error = _error(api.post("/api/sim/reset", content=chunks(), headers=headers), 413)
    assert error["code"] == "payload_too_large"
    # At the limit it is taken (and parsed).
    at_limit = text[:-1] + " " * (MAX_BODY_BYTES - len(text)) + "}"
    r = api.post("/api/sim/reset", content=at_limit.encode(), headers=headers)
    assert r.status_code == 200, r.text


def _with_mesh(vertices: object, faces: object, **extra: object) -> dict[str, object]:
    return {"seed": 1, "scene": "mesh", "mesh": {"vertices": vertices, "faces": faces}} | extra


_TETRA_V, _TETRA_F = tetrahedron(0.05)


@pytest.mark.parametrize(
    ("body", "message"),
    [
        (
            _with_mesh(_TETRA_V, _TETRA_F * 25_001),
            "body.mesh.faces: 100004 faces, at most 100000 are taken",
        ),
        (
            _with_mesh(_TETRA_V, [*_TETRA_F[:3], [1, 2, 4]]),
            "body.mesh.faces[3]: [1, 2, 4] has an index outside 0..3",
        ),
        (
            _with_mesh(_TETRA_V, [[-1, 2, 1], *_TETRA_F[1:]]),
            "body.mesh.faces[0]: [-1, 2, 1] has an index outside 0..3",
        ),
        (
            _with_mesh(_TETRA_V, [*_TETRA_F[:3], [1, 2, 2]]),
            "body.mesh.faces[3]: [1, 2, 2] repeats a vertex",
        ),
        (
            _with_mesh([[0, 0, 0], [0.05, 0, 0], [0, 0.05, 0], [0.05, 0.05, 0]], _TETRA_F),
            "body.mesh: degenerate shape: its vertices are flat (no volume)",
        ),
        (
            _with_mesh(*tetrahedron(0.015)),
            "body.mesh: size 0.015 m (largest bounding-box side) is under 0.02 m",
        ),
        (
            _with_mesh(*tetrahedron(0.7)),
            "body.mesh: size 0.7 m (largest bounding-box side) is over 0.6 m",
        ),
        (
            _with_mesh(_TETRA_V, _TETRA_F, mass_kg=0.001),
            "(it must sink)",
        ),
        ({"seed": 1, "scene": "mesh"}, "body.mesh: scene 'mesh' needs a mesh"),
        (
            _with_mesh(_TETRA_V, _TETRA_F) | {"scene": "urchin"},
            "body.mesh: only scene 'mesh' takes a mesh",
        ),
        ({"seed": 1, "scene": "urchin", "mass_kg": 2.0}, "body.mass_kg: only scene 'mesh'"),
        (_with_mesh(_TETRA_V, _TETRA_F, mass_kg=-1.0), "body.mass_kg: Input should be greater"),
        ({"seed": 1, "scene": "urchin", "realism": "wet"}, "body.realism: Input should be"),
    ],
)
def test_a_bad_mesh_reset_is_422_naming_the_problem(
    api: httpx.Client, body: dict[str, object], message: str
) -> None:
    error = _error(api.post("/api/sim/reset", json=body), 422)
    assert error["code"] == "invalid_input"
    assert message in error["message"], error["message"]


@pytest.mark.parametrize(
    ("token", "shown"), [("NaN", "nan"), ("1e999", "inf"), ("-Infinity", "-inf")]
)
def test_a_non_finite_coordinate_is_422(api: httpx.Client, token: str, shown: str) -> None:
    # Python's JSON reader takes these tokens (and overflows 1e999 to inf); the check names them.
    text = (
        f'{{"seed": 1, "scene": "mesh", "mesh": {{"vertices": [[0, 0, 0], [{token}, 0, 0], '
        '[0, 0.05, 0], [0, 0, 0.05]], "faces": [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]}}'
    )
    r = api.post("/api/sim/reset", content=text, headers={"Content-Type": "application/json"})
    message = _error(r, 422)["message"]
    assert f"body.mesh.vertices[1]: [{shown}, 0.0, 0.0] is not finite" in message, message
