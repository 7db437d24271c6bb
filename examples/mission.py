"""A mission script: scan, plan a grasp from two pixels, approve it, wait, report.

It talks to a running console over its REST API with the operator token, the way a mission
planner on the support vessel would. Every refusal comes back as JSON
`{"error": {"code", "message"}}` with a 4xx status; the script prints the message and stops.

    make run                                           # prints the URL with the token
    SEAGRASP_TOKEN=... .venv/bin/python examples/mission.py --sim-demo
    SEAGRASP_TOKEN=... .venv/bin/python examples/mission.py --p1 U V --p2 U V

`--p1/--p2` are the two antipodal points [u v] in pixels on the scan's 2D view (u = column,
v = row). Open `GET /api/scans/{id}/view.jpg` to choose them, or pass `--sim-demo` on the
simulated robot to have them computed from the sim's ground truth (a stand-in for the
operator, for demonstrations only).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import urllib.error
import urllib.request
from typing import Any


class MissionError(Exception):
    """A step the console refused, or one that did not end well."""


class ConsoleClient:
    """The console's REST API over the standard library alone (a plain install has no HTTP
    client package): JSON in and out, every 4xx/5xx a `MissionError` with the console's message."""

    def __init__(
        self, url: str, token: str, client_id: str = "mission-script", timeout_s: float = 60.0
    ) -> None:
        self.url = url.rstrip("/")
        self.headers = {"Authorization": f"Bearer {token}", "X-Seagrasp-Client": client_id}
        self.timeout_s = timeout_s

    def get(self, path: str, what: str) -> Any:
        return self._call("GET", path, None, what)

    def post(self, path: str, what: str, body: dict[str, Any] | None = None) -> Any:
        return self._call("POST", path, body, what)

    def _call(self, method: str, path: str, body: dict[str, Any] | None, what: str) -> Any:
        data = None if body is None else json.dumps(body).encode()
        headers = self.headers | ({"Content-Type": "application/json"} if data is not None else {})
        request = urllib.request.Request(self.url + path, data=data, headers=headers, method=method)
        try:
            with urllib.request.urlopen(request, timeout=self.timeout_s) as response:
                return json.loads(response.read() or b"null")
        except urllib.error.HTTPError as exc:
            text = exc.read().decode(errors="replace")
            try:
                message = json.loads(text)["error"]["message"]
            except (ValueError, KeyError, TypeError):
                message = text
            raise MissionError(f"{what} refused ({exc.code}): {message}") from None
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise MissionError(f"cannot reach the console at {self.url}: {reason}") from None


def _wait(
    client: ConsoleClient, path: str, final: tuple[str, ...], timeout_s: float, label: str
) -> dict:
    deadline = time.monotonic() + timeout_s
    last = None
    while True:
        body = client.get(path, f"reading {path}")
        line = f"{label}: {body['status']}" + (f" ({body.get('step')})" if body.get("step") else "")
        if "progress" in body:
            line += (
                f" {100 * body['progress']:.0f} %, {body['frames']} frames, {body['points']} points"
            )
        if line != last:
            print(line, flush=True)
            last = line
        if body["status"] in final:
            return body
        if time.monotonic() > deadline:
            raise MissionError(f"{label} did not finish within {timeout_s:.0f} s")
        time.sleep(0.5)


# Where an operator clicks on each scene's object, in the object's frame (x along the
# amphora's axis, z up): the middle of the part to grasp [m] and half its width across (its y),
# for the nominal shape (the amphora's lip band; 0.23 m its half-length, which a seeded
# amphora scales by 0.92-1.06, and its lip band with it).
DEMO_PARTS = {"amphora": ((0.216, 0.0, 0.11), 0.05), "urchin": ((0.0, 0.0, 0.045), 0.05)}
NOMINAL_HALF_LENGTH_M = {"amphora": 0.23}


def sim_demo_clicks(client: ConsoleClient, scan: dict) -> tuple[list[float], list[float]]:
    """The clicks an operator would make on the scan's 2D view, from the sim's ground truth
    (sim only): the two sides of the object's part, projected through the scan-start camera."""
    import numpy as np

    from server.pipeline.transforms import quat_wxyz_to_matrix

    obj = client.get("/api/sim/truth", "reading the sim's truth")["objects"][0]
    cam = client.get("/api/camera", "reading the camera")
    centre_obj, half_m = DEMO_PARTS[obj["name"]]
    R, p = quat_wxyz_to_matrix(obj["quaternion_wxyz"]), np.asarray(obj["position"])
    if obj["name"] in NOMINAL_HALF_LENGTH_M:
        half_length = float(((np.asarray(obj["mesh"]["vertices"]) - p) @ R[:, 0]).max())
        scale = half_length / NOMINAL_HALF_LENGTH_M[obj["name"]]
        centre_obj = (centre_obj[0] * scale, *centre_obj[1:])
    K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])
    # The view is the true camera's at the scan's first frame, the object's pose the true
    # world's: the scan's own `T_world_camera` is the navigation's (centimetres and a degree
    # or two off on a dive), so the clicks go through the true one.
    start = client.get(f"/api/sim/truth/scans/{scan['id']}", "reading the scan's true camera")
    T_camera_world = np.linalg.inv(np.asarray(start["T_world_camera"]))
    clicks = []
    for sign in (1.0, -1.0):
        p_world = p + R @ (np.asarray(centre_obj, dtype=float) + [0.0, sign * half_m, 0.0])
        p_cam = T_camera_world[:3, :3] @ p_world + T_camera_world[:3, 3]
        u, v = (K @ (p_cam / p_cam[2]))[:2]
        clicks.append([float(u), float(v)])
    return clicks[0], clicks[1]


def run(
    url: str,
    token: str,
    p1: list[float] | None,
    p2: list[float] | None,
    sim_demo: bool,
    speed: float | None,
) -> int:
    client = ConsoleClient(url, token)
    client.get("/api/health", "health check")
    state = client.get("/api/state", "reading the state")
    print(f"console: phase {state['phase']}, driver {state['driver']['kind']}")

    body = {"speed": speed} if speed is not None else {}
    scan_id = client.post("/api/scans", "starting the scan", body)["id"]
    scan = _wait(
        client, f"/api/scans/{scan_id}", ("done", "failed", "aborted"), 600, f"scan {scan_id}"
    )
    if scan["status"] != "done":
        raise MissionError(f"the scan {scan['status']}: {scan['error']}")

    if sim_demo:
        p1, p2 = sim_demo_clicks(client, scan)
    if p1 is None or p2 is None:
        raise MissionError("give --p1 U V and --p2 U V (or --sim-demo on the simulated robot)")
    print(f"grasp between p1 {p1[0]:.1f},{p1[1]:.1f} and p2 {p2[0]:.1f},{p2[1]:.1f}")
    plan = client.post(
        "/api/grasps", "planning", {"scan_id": scan_id, "p1": list(p1), "p2": list(p2)}
    )
    g, ik = plan["grasp"]["position"], plan["ik"]
    print(
        f"plan {plan['id']}: grasp at ({g[0]:.3f}, {g[1]:.3f}, {g[2]:.3f}) m, depth {plan['depth_m']:.3f} m, "
        f"{plan['points_used']} points; IK {'converged' if ik['converged'] else 'NOT converged'} "
        f"({1e3 * ik['position_error_m']:.3f} mm, {ik['iterations']} iterations)"
    )

    client.post(f"/api/grasps/{plan['id']}/approve", "approving")
    done = _wait(
        client,
        f"/api/grasps/{plan['id']}",
        ("succeeded", "failed", "aborted"),
        900,
        f"grasp {plan['id']}",
    )
    if done["status"] != "succeeded":
        raise MissionError(f"the grasp {done['status']}: {done['error']}")
    print("the object is held and lifted")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default=os.environ.get("SEAGRASP_URL", "http://127.0.0.1:8000"))
    parser.add_argument(
        "--token",
        default=os.environ.get("SEAGRASP_TOKEN"),
        help="operator token (default: $SEAGRASP_TOKEN)",
    )
    parser.add_argument("--p1", type=float, nargs=2, metavar=("U", "V"))
    parser.add_argument("--p2", type=float, nargs=2, metavar=("U", "V"))
    parser.add_argument(
        "--speed", type=float, help="sweep speed of the elbow [rad/s] (default: config)"
    )
    parser.add_argument(
        "--sim-demo",
        action="store_true",
        help="simulated robot only: compute the clicks from the sim's ground truth",
    )
    args = parser.parse_args()
    if not args.token:
        parser.error("no token: pass --token or set SEAGRASP_TOKEN (printed by `seagrasp serve`)")
    try:
        return run(args.url, args.token, args.p1, args.p2, args.sim_demo, args.speed)
    except MissionError as exc:
        print(f"mission stopped: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
