"""The operator token: every /api route but health needs it, and so does the websocket."""

from __future__ import annotations

import httpx
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from .live import TOKEN, Console

PROTECTED = [
    ("GET", "/api/state"),
    ("GET", "/api/camera"),
    ("GET", "/api/camera/frame.jpg"),
    ("GET", "/api/sim/truth"),
    ("POST", "/api/sim/reset"),
    ("POST", "/api/sim/disturb"),
    ("POST", "/api/sim/station_keeping"),
]


def test_health_needs_no_token(anon: httpx.Client) -> None:
    r = anon.get("/api/health")
    assert r.status_code == 200
    assert r.json() == {"status": "ok"}


@pytest.mark.parametrize(("method", "path"), PROTECTED)
@pytest.mark.parametrize("authorization", [None, "Bearer wrong", f"Basic {TOKEN}", "Bearer"])
def test_rest_refuses_missing_or_wrong_token(
    anon: httpx.Client, method: str, path: str, authorization: str | None
) -> None:
    headers = {"Authorization": authorization} if authorization else {}
    # A valid body, so only the token can be the reason for refusing it.
    body = {"seed": 1, "scene": "amphora"} if path.endswith("reset") else None
    r = anon.request(method, path, headers=headers, json=body)
    assert r.status_code == 401, r.text
    assert r.headers["www-authenticate"] == "Bearer"
    error = r.json()["error"]
    assert error["code"] == "unauthorized"
    assert "token" in error["message"]


def test_rest_accepts_the_token(api: httpx.Client) -> None:
    assert api.get("/api/state").status_code == 200


@pytest.mark.parametrize("query", ["", "?token=", "?token=wrong", f"?token={TOKEN}x"])
def test_websocket_refuses_missing_or_wrong_token(console: Console, query: str) -> None:
    with pytest.raises(InvalidStatus) as refused, connect(console.ws_url + query, open_timeout=10):
        pass
    response = refused.value.response
    assert response.status_code == 401
    assert b'"unauthorized"' in response.body


def test_websocket_accepts_the_token(console: Console) -> None:
    with connect(f"{console.ws_url}?token={TOKEN}", open_timeout=10) as ws:
        assert ws.recv(timeout=10)


def test_page_loads_without_token(anon: httpx.Client) -> None:
    page = anon.get("/")
    assert page.status_code == 200
    assert page.headers["content-type"].startswith("text/html")
    assert 'aria-label="Camera view"' in page.text
    assert 'aria-label="Phase"' in page.text
    for asset in ("/static/app.js", "/static/style.css"):
        assert asset in page.text
        assert anon.get(asset).status_code == 200
