"""Every error is JSON `{"error": {"code", "message"}}`; bad input is a 4xx naming the field."""

from __future__ import annotations

import httpx
import pytest


def _error(r: httpx.Response, status: int) -> dict[str, str]:
    assert r.status_code == status, r.text
    body = r.json()
    assert set(body) == {"error"}
    assert set(body["error"]) == {"code", "message"}
    return body["error"]


@pytest.mark.parametrize(
    ("body", "expected"),
    [
        ({"seed": "abc", "scene": "amphora"}, "body.seed: Input should be a valid integer"),
        ({"seed": "5", "scene": "amphora"}, "body.seed: Input should be a valid integer"),
        ({"seed": 1.5, "scene": "amphora"}, "body.seed: Input should be a valid integer"),
        ({"seed": -1, "scene": "amphora"}, "body.seed: Input should be greater than or equal to 0"),
        ({"scene": "amphora"}, "body.seed: Field required"),
        ({"seed": 1, "scene": "amphora", "sede": 2}, "body.sede: Extra inputs are not permitted"),
    ],
)
def test_bad_reset_body_is_422_naming_the_field(
    api: httpx.Client, body: object, expected: str
) -> None:
    error = _error(api.post("/api/sim/reset", json=body), 422)
    assert error["code"] == "invalid_input"
    assert expected in error["message"]


def test_bad_scene_is_422_naming_the_allowed_values(api: httpx.Client) -> None:
    error = _error(api.post("/api/sim/reset", json={"seed": 1, "scene": "wreck"}), 422)
    assert error["message"].startswith("body.scene:")
    assert "'amphora'" in error["message"] and "'urchin'" in error["message"]


def test_malformed_json_is_422(api: httpx.Client) -> None:
    r = api.post(
        "/api/sim/reset", content=b'{"seed": 1,', headers={"Content-Type": "application/json"}
    )
    assert _error(r, 422)["message"].startswith("body: invalid JSON at character 11")


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"force_N": [1e6, 0, 0], "duration_s": 1.0}, "force_N"),
        ({"force_N": [0, 0], "duration_s": 1.0}, "body.force_N"),
        ({"force_N": [0, 0, 0], "torque_z_Nm": 1e6, "duration_s": 1.0}, "torque_z_Nm"),
        ({"force_N": [0, 0, 0], "duration_s": 0.0}, "duration_s"),
        ({"force_N": [0, 0, 0], "duration_s": 1e6}, "duration_s"),
    ],
)
def test_out_of_bounds_disturb_is_422(api: httpx.Client, body: object, field: str) -> None:
    error = _error(api.post("/api/sim/disturb", json=body), 422)
    assert field in error["message"]


def test_station_keeping_wants_a_boolean(api: httpx.Client) -> None:
    error = _error(api.post("/api/sim/station_keeping", json={"enabled": "yes"}), 422)
    assert error["message"].startswith("body.enabled:")


def test_unknown_route_is_404_json(api: httpx.Client, anon: httpx.Client) -> None:
    for client in (api, anon):
        error = _error(client.get("/api/nothing-here"), 404)
        assert error["code"] == "not_found"
        assert "/api/nothing-here" in error["message"]
    assert _error(anon.get("/static/missing.js"), 404)["code"] == "not_found"


def test_wrong_method_is_405_json(api: httpx.Client) -> None:
    r = api.delete("/api/state")
    error = _error(r, 405)
    assert error["code"] == "method_not_allowed"
    assert "GET" in error["message"] and "GET" in r.headers["allow"]


def test_server_keeps_serving_after_bad_requests(api: httpx.Client) -> None:
    for _ in range(3):
        api.post("/api/sim/reset", json={"seed": "x"})
        api.post(
            "/api/sim/reset", content=b"\xff\xfe", headers={"Content-Type": "application/json"}
        )
        api.post("/api/sim/disturb", json={"force_N": "up"})
        api.get("/api/../../etc/passwd")
    assert api.get("/api/health").json() == {"status": "ok"}
    assert api.get("/api/state").status_code == 200
    assert api.get("/api/camera/frame.jpg").status_code == 200
