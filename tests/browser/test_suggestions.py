"""A mission on a suggested grasp, in real Chromium: Suggest grasps, pick the best one (its two
points fill p1 and p2, still draggable), plan, approve, confirm; the object is lifted."""

from __future__ import annotations

import math
import re

import numpy as np
from playwright.sync_api import expect

from server.pipeline.transforms import quat_wxyz_to_matrix

from .conftest import (
    expect_execution_succeeded,
    expect_phase,
    expect_phase_on_robot_clock,
    reset_from_the_page,
    reset_sim,
    shot,
)


def test_a_mission_on_a_suggested_grasp(open_page, api) -> None:
    reset_sim(api, "urchin", seed=0)
    page = open_page()
    page.get_by_role("button", name="Take control").click()
    expect(page.get_by_text("You have control")).to_be_visible()
    suggest = page.get_by_role("button", name="Suggest grasps")
    if not api.get("/api/scans").json():  # the package's console may hold earlier tests' scans
        expect(suggest).to_be_disabled()  # no scan yet

    page.get_by_label("Sweep speed (rad/s)").fill("0.1")
    reset_from_the_page(page, "urchin", 0)
    page.get_by_role("button", name="Scan", exact=True).click()
    expect_phase_on_robot_clock(page, api, "scanned")
    expect(suggest).to_be_enabled()

    with page.expect_response(re.compile(r"/api/scans/[^/]+/suggestions$")) as answer:
        suggest.click()
    suggestions = answer.value.json()["suggestions"]
    assert suggestions, answer.value.json()["reason"]
    listed = page.get_by_role("list", name="Suggested grasps")
    expect(listed).to_be_visible()
    expect(listed.get_by_role("button")).to_have_count(len(suggestions))
    best = listed.get_by_role("button", name=re.compile(r"^Suggestion 1: score"))
    expect(best).to_contain_text(f"{suggestions[0]['score']:.2f}")
    expect(best).to_contain_text(suggestions[0]["why"][:30])
    shot(page, "suggested-01-listed")

    # Picking it fills the points with its pixels and the slab with its width.
    best.click()
    p1, p2 = suggestions[0]["p1"], suggestions[0]["p2"]
    expect(page.locator("#p1")).to_have_text(f"{p1[0]:.0f}, {p1[1]:.0f}")
    expect(page.locator("#p2")).to_have_text(f"{p2[0]:.0f}, {p2[1]:.0f}")
    slab = float(page.get_by_label("Slab width (mm)").input_value())
    assert abs(slab / 1000 - suggestions[0]["slab_width_m"]) < 1e-9
    expect(best).to_have_class(re.compile(r"\bpicked\b"))
    shot(page, "suggested-02-picked")

    page.get_by_role("button", name="Plan grasp").click()
    expect_phase(page, "planned", 30_000)
    plan = api.get("/api/grasps").json()[-1]
    np.testing.assert_allclose(plan["p1"], p1, atol=1e-9)
    np.testing.assert_allclose(plan["p2"], p2, atol=1e-9)
    # The plan is the suggestion's grasp.
    d = np.linalg.norm(np.subtract(plan["grasp"]["position"], suggestions[0]["grasp"]["position"]))
    R = quat_wxyz_to_matrix(plan["grasp"]["quaternion_wxyz"]).T @ quat_wxyz_to_matrix(
        suggestions[0]["grasp"]["quaternion_wxyz"]
    )
    angle = math.degrees(math.acos(float(np.clip((np.trace(R) - 1) / 2, -1, 1))))
    assert d < 1e-3 and angle < 1.0, (plan["grasp"], suggestions[0]["grasp"])

    before = api.get("/api/sim/truth").json()["objects"][0]["position"][2]
    page.get_by_role("button", name="Approve").click()
    expect(page.get_by_role("dialog")).to_be_visible()
    page.get_by_role("button", name="Confirm").click()
    expect_execution_succeeded(page, api, plan["id"])
    shot(page, "suggested-03-succeeded")
    assert api.get(f"/api/grasps/{plan['id']}").json()["status"] == "succeeded"
    assert api.get("/api/sim/truth").json()["objects"][0]["position"][2] > before + 0.02
