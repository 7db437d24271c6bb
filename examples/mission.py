"""A mission script: scan, plan a grasp from two pixels, approve it, wait, report.

It talks to a running console over its REST API with the operator token, the way a mission
planner on the support vessel would. Every refusal comes back as JSON
`{"error": {"code", "message"}}` with a 4xx status; the script prints the message and stops.

    seagrasp serve &                                   # prints the URL with the token
    SEAGRASP_TOKEN=... python examples/mission.py --p1 320 180 --p2 320 300

`--p1/--p2` are the two antipodal points [u v] in pixels on the scan's 2D view (u = column,
v = row). Open `GET /api/scans/{id}/view.jpg` to choose them, or pass `--sim-demo` on the
simulated robot to have them computed from the sim's ground truth (a stand-in for the
operator, for demonstrations only).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import httpx


class MissionError(Exception):
    """A step the console refused, or one that did not end well."""


def _check(response: httpx.Response, what: str) -> dict:
    if response.status_code >= 400:
        try:
            message = response.json()["error"]["message"]
        except (ValueError, KeyError):
            message = response.text
        raise MissionError(f"{what} refused ({response.status_code}): {message}")
    return response.json()


def _wait(client: httpx.Client, path: str, final: tuple[str, ...], timeout_s: float, label: str) -> dict:
    deadline = time.monotonic() + timeout_s
    last = None
    while True:
        body = _check(client.get(path), f"reading {path}")
        line = f"{label}: {body['status']}" + (f" ({body.get('step')})" if body.get("step") else "")
        if "progress" in body:
            line += f" {100 * body['progress']:.0f} %, {body['frames']} frames, {body['points']} points"
        if line != last:
            print(line, flush=True)
            last = line
        if body["status"] in final:
            return body
        if time.monotonic() > deadline:
            raise MissionError(f"{label} did not finish within {timeout_s:.0f} s")
        time.sleep(0.5)


def sim_demo_clicks(client: httpx.Client, scan: dict) -> tuple[list[float], list[float]]:
    """The clicks an operator would make, from the sim's ground truth (sim only)."""
    import numpy as np

    from server.drivers.base import VehiclePose
    from server.drivers.sim.driver import ObjectTruth, SimTruth
    from server.drivers.sim.evaluation import clicks_from_truth

    t = _check(client.get("/api/sim/truth"), "reading the sim's truth")
    objs = tuple(ObjectTruth(o["name"], tuple(o["position"]), tuple(o["quaternion_wxyz"]),
                             np.array(o["mesh"]["vertices"]), np.array(o["mesh"]["faces"]))
                 for o in t["objects"])
    truth = SimTruth(t["stamp_s"], VehiclePose(**t["vehicle"]), t["floor_z"], objs, np.array(t["T_world_camera"]))
    cam = _check(client.get("/api/camera"), "reading the camera")
    K = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]])
    return clicks_from_truth(truth, np.array(scan["T_world_camera"]), K)


def run(url: str, token: str, p1: list[float] | None, p2: list[float] | None, sim_demo: bool,
        speed: float | None) -> int:
    headers = {"Authorization": f"Bearer {token}", "X-Seagrasp-Client": "mission-script"}
    with httpx.Client(base_url=url, headers=headers, timeout=60.0) as client:
        _check(client.get("/api/health"), "health check")
        state = _check(client.get("/api/state"), "reading the state")
        print(f"console: phase {state['phase']}, driver {state['driver']['kind']}")

        body = {"speed": speed} if speed is not None else {}
        scan_id = _check(client.post("/api/scans", json=body), "starting the scan")["id"]
        scan = _wait(client, f"/api/scans/{scan_id}", ("done", "failed", "aborted"), 600, f"scan {scan_id}")
        if scan["status"] != "done":
            raise MissionError(f"the scan {scan['status']}: {scan['error']}")

        if sim_demo:
            p1, p2 = sim_demo_clicks(client, scan)
        if p1 is None or p2 is None:
            raise MissionError("give --p1 U V and --p2 U V (or --sim-demo on the simulated robot)")
        print(f"grasp between p1 {p1[0]:.1f},{p1[1]:.1f} and p2 {p2[0]:.1f},{p2[1]:.1f}")
        plan = _check(client.post("/api/grasps", json={"scan_id": scan_id, "p1": p1, "p2": p2}), "planning")
        g, ik = plan["grasp"]["position"], plan["ik"]
        print(f"plan {plan['id']}: grasp at ({g[0]:.3f}, {g[1]:.3f}, {g[2]:.3f}) m, depth {plan['depth_m']:.3f} m, "
              f"{plan['points_used']} points; IK {'converged' if ik['converged'] else 'NOT converged'} "
              f"({1e3 * ik['position_error_m']:.3f} mm, {ik['iterations']} iterations)")

        _check(client.post(f"/api/grasps/{plan['id']}/approve"), "approving")
        done = _wait(client, f"/api/grasps/{plan['id']}", ("succeeded", "failed", "aborted"), 900,
                     f"grasp {plan['id']}")
        if done["status"] != "succeeded":
            raise MissionError(f"the grasp {done['status']}: {done['error']}")
        print("the object is held and lifted")
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--url", default=os.environ.get("SEAGRASP_URL", "http://127.0.0.1:8000"))
    parser.add_argument("--token", default=os.environ.get("SEAGRASP_TOKEN"),
                        help="operator token (default: $SEAGRASP_TOKEN)")
    parser.add_argument("--p1", type=float, nargs=2, metavar=("U", "V"))
    parser.add_argument("--p2", type=float, nargs=2, metavar=("U", "V"))
    parser.add_argument("--speed", type=float, help="sweep speed of the elbow [rad/s] (default: config)")
    parser.add_argument("--sim-demo", action="store_true",
                        help="simulated robot only: compute the clicks from the sim's ground truth")
    args = parser.parse_args()
    if not args.token:
        parser.error("no token: pass --token or set SEAGRASP_TOKEN (printed by `seagrasp serve`)")
    try:
        return run(args.url, args.token, args.p1, args.p2, args.sim_demo, args.speed)
    except MissionError as exc:
        print(f"mission stopped: {exc}", file=sys.stderr)
        return 1
    except httpx.HTTPError as exc:
        print(f"mission stopped: cannot reach the console at {args.url}: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
