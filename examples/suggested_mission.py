"""A mission script on the console's suggestions: scan, take the best suggested grasp, plan it,
approve it, wait, report.

Like `examples/mission.py`, over the REST API with the operator token and the standard
library only; instead of two pixels chosen by a person it asks the console for its ranked
grasps on the scan (`POST /api/scans/{id}/suggestions`) and plans the best one with its own
slab (`width_m` = its `slab_width_m`), which gives the grasp the suggestion announced.

    make run                                                    # prints the URL with the token
    SEAGRASP_TOKEN=... .venv/bin/python examples/suggested_mission.py [--k 5] [--pick 1]

`--pick N` takes the N-th suggestion instead of the best (1 = the best); `--dry-run` stops
after the plan, before anything moves.
"""

from __future__ import annotations

import argparse
import os
import sys

from mission import ConsoleClient, MissionError, _wait  # examples/mission.py, beside this file


def run(url: str, token: str, k: int, pick: int, speed: float | None, dry_run: bool) -> int:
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

    answer = client.post(f"/api/scans/{scan_id}/suggestions", "asking for suggestions", {"k": k})
    suggestions = answer["suggestions"]
    if not suggestions:
        raise MissionError(f"nothing to grasp on the scan: {answer['reason']}")
    for n, s in enumerate(suggestions, 1):
        print(f"  {n}. score {s['score']:.2f}, {100 * s['object_width_m']:.0f} cm: {s['why']}")
    if not 1 <= pick <= len(suggestions):
        raise MissionError(f"--pick {pick}: there are {len(suggestions)} suggestions")
    best = suggestions[pick - 1]
    p1, p2 = best["p1"], best["p2"]
    print(f"taking {pick}: p1 {p1[0]:.1f},{p1[1]:.1f} p2 {p2[0]:.1f},{p2[1]:.1f}")

    plan = client.post(
        "/api/grasps",
        "planning",
        {"scan_id": scan_id, "p1": p1, "p2": p2, "width_m": best["slab_width_m"]},
    )
    g, ik = plan["grasp"]["position"], plan["ik"]
    print(
        f"plan {plan['id']}: grasp at ({g[0]:.3f}, {g[1]:.3f}, {g[2]:.3f}) m, depth {plan['depth_m']:.3f} m, "
        f"{plan['points_used']} points; IK {'converged' if ik['converged'] else 'NOT converged'} "
        f"({1e3 * ik['position_error_m']:.3f} mm, {ik['iterations']} iterations)"
    )
    if dry_run:
        print("dry run: not approved")
        return 0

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
    parser.add_argument("--k", type=int, default=5, help="suggestions to ask for (1..20)")
    parser.add_argument("--pick", type=int, default=1, help="which one to take (1 = the best)")
    parser.add_argument(
        "--speed", type=float, help="sweep speed of the sweep joint (default: config)"
    )
    parser.add_argument("--dry-run", action="store_true", help="stop after the plan")
    args = parser.parse_args()
    if not args.token:
        parser.error("no token: pass --token or set SEAGRASP_TOKEN (printed by `seagrasp serve`)")
    try:
        return run(args.url, args.token, args.k, args.pick, args.speed, args.dry_run)
    except MissionError as exc:
        print(f"mission stopped: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
