"""The 3D view through the console's own port: viser's client and websocket under `/viser/`,
behind the operator token (a Bearer header, or the cookie the page sets when opened with
`?token=`), the cookie counting under `/viser` only."""

from __future__ import annotations

import asyncio
import gzip
import secrets
import ssl
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import msgspec
import pytest
import viser
import zstandard
from websockets.asyncio.client import connect as aconnect
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import ClientConnection, connect

from server.config import Config
from server.operators import add_operator, operators_path, read_operators, revoke_operator
from server.tls import make_certificates

from .live import AUTH, TOKEN, Console, running_console

SUBPROTOCOL = f"viser-v{viser.__version__}"
# What viser serves as its client (one self-contained page).
CLIENT_HTML = (Path(viser.__file__).parent / "client" / "build" / "index.html").read_bytes()


def _cookie_name(console: Console) -> str:
    return f"seagrasp_token_{httpx.URL(console.base_url).port}"


@pytest.fixture
def cookie(console: Console) -> Iterator[str]:
    """`name=value` of the cookie the page's URL with the token sets."""
    with httpx.Client(base_url=console.base_url, timeout=30.0) as client:
        r = client.get("/", params={"token": TOKEN})
    assert r.status_code == 200
    yield f"{_cookie_name(console)}={r.cookies[_cookie_name(console)]}"


def _names(message: bytes) -> set[str]:
    """The scene node names in one of viser's websocket messages (8-byte sizes, zstd msgpack,
    then raw buffers)."""
    size = int.from_bytes(message[:8], "little")
    compressed = int.from_bytes(message[8:16], "little")
    inner = zstandard.ZstdDecompressor().decompress(message[16 : 16 + compressed], size)
    batch = msgspec.msgpack.decode(inner)
    return {m["name"] for m in batch["messages"] if isinstance(m.get("name"), str)}


def _scene_names(ws: ClientConnection, wanted: set[str], limit: int = 200) -> set[str]:
    seen: set[str] = set()
    for _ in range(limit):
        message = ws.recv(timeout=30)
        assert isinstance(message, bytes), "viser sends binary messages"
        seen |= _names(message)
        if wanted <= seen:
            break
    return seen


def test_the_3d_view_is_refused_without_a_token(console: Console, anon: httpx.Client) -> None:
    for path in ("/viser/", "/viser"):
        r = anon.get(path)
        assert r.status_code == 401, path
        assert r.json()["error"]["code"] == "unauthorized"
        assert "?token=" in r.json()["error"]["message"]
    wrong = anon.get("/viser/", headers={"Authorization": "Bearer nope"})
    assert wrong.status_code == 401
    assert anon.get("/viser/", params={"token": "nope"}).status_code == 401
    wrong_cookie = {"Cookie": f"{_cookie_name(console)}=nope"}
    assert anon.get("/viser/", headers=wrong_cookie).status_code == 401


def test_the_3d_view_is_served_with_the_bearer_token(api: httpx.Client) -> None:
    # As a browser asks: gzip passes through as viser encoded it.
    r = api.get("/viser/", headers={"Accept-Encoding": "gzip"})
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert r.headers["content-encoding"] == "gzip"
    assert r.content == CLIENT_HTML  # httpx decoded viser's gzip
    plain = api.get("/viser", headers={"Accept-Encoding": "identity"})
    assert plain.status_code == 200
    assert plain.headers.get("content-encoding", "identity") == "identity"
    assert plain.content == CLIENT_HTML
    # viser's own 404 for what it does not have.
    assert api.get("/viser/no-such-file.js").status_code == 404


def test_the_page_url_sets_a_cookie_for_the_3d_view_only(
    console: Console, anon: httpx.Client, cookie: str
) -> None:
    r = anon.get("/", params={"token": TOKEN})
    header = r.headers["set-cookie"]
    attributes = {a.strip().lower() for a in header.split(";")}
    assert f"{_cookie_name(console)}={TOKEN}".lower() in attributes
    assert {"httponly", "samesite=strict", "path=/viser"} <= attributes
    assert "secure" not in attributes  # plain HTTP: a Secure cookie would never come back
    # A wrong token sets nothing (the page then says the token is wrong).
    assert "set-cookie" not in anon.get("/", params={"token": "nope"}).headers
    assert "set-cookie" not in anon.get("/").headers

    served = anon.get("/viser/", headers={"Cookie": cookie})
    assert served.status_code == 200 and served.content == CLIENT_HTML
    # The cookie counts under /viser only: no API route takes it.
    assert anon.get("/api/state", headers={"Cookie": cookie}).status_code == 401
    assert anon.get("/api/ui", headers={"Cookie": cookie}).status_code == 401


def test_the_3d_view_url_with_the_token_sets_the_cookie(
    console: Console, anon: httpx.Client
) -> None:
    r = anon.get("/viser/", params={"token": TOKEN})
    assert r.status_code == 200 and r.content == CLIENT_HTML
    assert r.cookies[_cookie_name(console)] == TOKEN


def test_the_3d_views_websocket_through_the_console_port(console: Console, cookie: str) -> None:
    viewer = console.app.state.viewer
    before = len(viewer.server.get_clients())
    base = console.base_url.replace("http://", "ws://")
    wanted = {"/world", "/floor_grid", "/laser/plane"}
    # Both ways in: the cookie (as the embedded client sends it, to the page's URL without its
    # trailing slash) and the Bearer token; and under /viser/ too.
    for path, headers in (
        ("/viser", {"Cookie": cookie}),
        ("/viser/", AUTH),
    ):
        with connect(
            base + path, subprotocols=[SUBPROTOCOL], additional_headers=headers, open_timeout=30
        ) as ws:
            assert ws.subprotocol == SUBPROTOCOL
            # Relayed as viser sends them: nothing deflated on the console's event loop.
            assert "Sec-WebSocket-Extensions" not in ws.response.headers
            names = _scene_names(ws, wanted)
            assert wanted <= names, names
            assert any(n.startswith("/robot/") for n in names), names
            # The other way: viser counts a client once it tells its camera.
            position = (1.0, -2.0, 0.5 + len(path))
            ws.send(_camera_message(position))

            def cameras() -> list[tuple[float, ...]]:
                clients = viewer.server.get_clients().values()
                return [tuple(c.camera.position) for c in clients]

            assert _eventually(lambda p=position: p in cameras()), cameras()
            assert len(viewer.server.get_clients()) == before + 1
        # Closed, it is gone again before the next way in is tried (viser drops a client a
        # little after its socket closes).
        assert _eventually(lambda: len(viewer.server.get_clients()) == before)


def test_the_3d_views_websocket_never_opens_without_a_token(console: Console) -> None:
    viewer = console.app.state.viewer
    before = len(viewer.server.get_clients())
    base = console.base_url.replace("http://", "ws://")
    for path, headers in (
        ("/viser", {}),
        ("/viser/", {"Cookie": f"{_cookie_name(console)}=nope"}),
        ("/viser", {"Authorization": "Bearer nope"}),
    ):
        with pytest.raises(InvalidStatus) as refused:
            connect(base + path, subprotocols=[SUBPROTOCOL], additional_headers=headers)
        assert refused.value.response.status_code == 401, (path, headers)
        assert b"unauthorized" in refused.value.response.body
    assert len(viewer.server.get_clients()) == before


def test_the_cookie_counts_only_from_the_consoles_own_pages(console: Console, cookie: str) -> None:
    """Another site on the same host (same-site to the browser, so it would send the cookie)
    cannot open the 3D view's socket with it; the console's own page can."""
    base = console.base_url.replace("http://", "ws://")
    with pytest.raises(InvalidStatus) as refused:
        connect(
            base + "/viser",
            subprotocols=[SUBPROTOCOL],
            additional_headers={"Cookie": cookie},
            origin="http://127.0.0.1:1",  # type: ignore[arg-type]
        )
    assert refused.value.response.status_code == 401
    with connect(
        base + "/viser",
        subprotocols=[SUBPROTOCOL],
        additional_headers={"Cookie": cookie},
        origin=console.base_url,  # type: ignore[arg-type]
        open_timeout=30,
    ) as ws:
        assert ws.subprotocol == SUBPROTOCOL
        assert "/world" in _scene_names(ws, {"/world"})


def test_a_viewer_sees_the_3d_view_until_their_token_is_revoked(
    console: Console, config: Config
) -> None:
    path = operators_path(config.server.data_dir)
    name = f"vera-{secrets.token_hex(3)}"
    token = add_operator(path, name, "viewer")
    base = console.base_url.replace("http://", "ws://")
    try:
        with httpx.Client(base_url=console.base_url, timeout=30.0) as c:
            r = c.get("/", params={"token": token})
            cookie = f"{_cookie_name(console)}={r.cookies[_cookie_name(console)]}"
            assert c.get("/viser/", headers={"Cookie": cookie}).status_code == 200
        with connect(
            base + "/viser", subprotocols=[SUBPROTOCOL], additional_headers={"Cookie": cookie}
        ) as ws:
            assert "/world" in _scene_names(ws, {"/world"})
            revoke_operator(path, name)
            revoked = time.monotonic()
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    ws.recv(timeout=10)
        closed_after_s = time.monotonic() - revoked
        assert closed.value.rcvd is not None, "the console did not close the 3D view's socket"
        assert closed.value.rcvd.code == 1008 and name in closed.value.rcvd.reason
        assert closed_after_s < 2.0, closed_after_s  # picked up within a second, plus slack
        with httpx.Client(base_url=console.base_url, timeout=30.0) as c:
            assert c.get("/viser/", headers={"Cookie": cookie}).status_code == 401
        with pytest.raises(InvalidStatus) as refused:
            connect(
                base + "/viser", subprotocols=[SUBPROTOCOL], additional_headers={"Cookie": cookie}
            )
        assert refused.value.response.status_code == 401
    finally:
        if name in read_operators(path):
            revoke_operator(path, name)


def test_viser_answers_gzip_as_the_proxy_passes_it(api: httpx.Client) -> None:
    """The bytes on the wire are viser's gzip, not re-encoded by the console."""
    with api.stream("GET", "/viser/", headers={"Accept-Encoding": "gzip"}) as r:
        raw = b"".join(r.iter_raw())
    assert gzip.decompress(raw) == CLIENT_HTML
    assert int(r.headers["content-length"]) == len(raw)


def _camera_message(position: tuple[float, float, float]) -> bytes:
    """What viser's client sends when its camera moves (msgpack, as viser decodes it)."""
    return msgspec.msgpack.encode(
        {
            "type": "ViewerCameraMessage",
            "wxyz": (1.0, 0.0, 0.0, 0.0),
            "position": position,
            "fov": 1.0,
            "near": 0.01,
            "far": 100.0,
            "image_height": 480,
            "image_width": 640,
            "look_at": (0.0, 0.0, 0.0),
            "up_direction": (0.0, 0.0, 1.0),
        }
    )


def _eventually(predicate: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.05)
    return predicate()


@pytest.fixture(scope="module")
def tls(
    config: Config, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[tuple[Console, ssl.SSLContext]]:
    """A console over TLS with a certificate from `make-cert`, and a client context that
    trusts its CA (and verifies names)."""
    certs = make_certificates(["127.0.0.1"], tmp_path_factory.mktemp("viser-tls"))
    served = config.replace(
        **{"server.tls_cert": str(certs.cert), "server.tls_key": str(certs.key)}
    )
    with running_console(served) as console:
        yield console, ssl.create_default_context(cafile=str(certs.ca_cert))


def test_the_3d_view_over_https_and_wss(tls: tuple[Console, ssl.SSLContext]) -> None:
    console, trusting = tls
    assert console.base_url.startswith("https://")
    with httpx.Client(base_url=console.base_url, verify=trusting, timeout=30.0) as c:
        assert c.get("/viser/").status_code == 401
        opened = c.get("/", params={"token": TOKEN})
        attributes = {a.strip().lower() for a in opened.headers["set-cookie"].split(";")}
        assert {"secure", "httponly", "samesite=strict", "path=/viser"} <= attributes
        cookie = f"{_cookie_name(console)}={TOKEN}"
        served = c.get("/viser/", headers={"Cookie": cookie, "Accept-Encoding": "gzip"})
        assert served.status_code == 200 and served.content == CLIENT_HTML
        assert c.get("/api/state", headers={"Cookie": cookie}).status_code == 401
    wss = console.base_url.replace("https://", "wss://")
    with pytest.raises(InvalidStatus) as refused:
        asyncio.run(_open_over_wss(wss + "/viser", trusting))
    assert refused.value.response.status_code == 401
    subprotocol, names = asyncio.run(
        _open_over_wss(
            wss + "/viser",
            trusting,
            {"Cookie": cookie},
            console.base_url,
            {"/world", "/floor_grid"},
        )
    )
    assert subprotocol == SUBPROTOCOL
    assert {"/world", "/floor_grid"} <= names


async def _open_over_wss(
    url: str,
    trusting: ssl.SSLContext,
    headers: dict[str, str] | None = None,
    origin: str | None = None,
    wanted: frozenset[str] | set[str] = frozenset(),
) -> tuple[str | None, set[str]]:
    """Open the 3D view's websocket over TLS with websockets' asyncio client; its subprotocol
    and the scene names seen until `wanted` are all there. Not the sync client: over TLS it
    has lost its upgrade request about once in 250 connections, against a bare uvicorn too
    (the server never sees the request and the client waits out its timeout); its asyncio
    client, and the same request written by hand, lost none in 3,000."""
    async with aconnect(
        url,
        subprotocols=[SUBPROTOCOL],  # type: ignore[list-item]
        additional_headers=headers,
        origin=origin,  # type: ignore[arg-type]
        ssl=trusting,
        open_timeout=30,
    ) as ws:
        seen: set[str] = set()
        for _ in range(200):
            if wanted <= seen:
                break
            message = await asyncio.wait_for(ws.recv(), timeout=30)
            assert isinstance(message, bytes), "viser sends binary messages"
            seen |= _names(message)
        return ws.subprotocol, seen
