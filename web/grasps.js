// The grasp records this page shows: the newest plan on the newest scan, kept fresh from the
// `grasp_progress` events, and its outcome said in the alerts once.

import { get } from "./api.js";
import { alertMsg } from "./alerts.js";
import { describe, reason } from "./dom.js";
import { renderPlanSummary } from "./grasp_panel.js";
import { render, s } from "./state.js";
import { grasp } from "./widgets.js";

/** Make `g` the plan this page shows (summary, grasp view). */
export function showPlan(g) {
  s.grasp = g;
  grasp.setPlan(g);
  renderPlanSummary();
  render();
}

export async function refreshGrasp(id) {
  try {
    const g = await get(`/api/grasps/${id}`);
    if (s.grasp && s.grasp.id !== id && s.grasp.created_utc > g.created_utc) return;
    if (s.grasp && s.grasp.id === g.id && s.grasp.status !== g.status) graspOutcome(g);
    showPlan(g);
  } catch (err) {
    alertMsg("warn", `Could not read grasp ${id}: ${describe(err)}`);
  }
}

/** A plan made by another console (or a script) on this page's scan shows here too. */
export async function loadLatestGrasp() {
  try {
    const plan = (await get("/api/grasps")).filter((g) => s.scan && g.scan_id === s.scan.id).at(-1);
    if (plan && (!s.grasp || s.grasp.id !== plan.id)) {
      s.planError = "";
      showPlan(plan);
    }
  } catch (err) {
    alertMsg("warn", `Could not read the plans: ${describe(err)}`);
  }
}

/** The `grasp_progress` event: a grasp's status and step changed. */
export function onGraspProgress(e) {
  if (s.grasp && s.grasp.id === e.id) {
    if (s.grasp.status !== e.status) graspOutcome(e);
    Object.assign(s.grasp, { status: e.status, step: e.step, error: e.error });
  }
  refreshGrasp(e.id);
  render();
}

function graspOutcome(g) {
  if (g.status === "failed") alertMsg("bad", `Grasp failed: ${reason(g)}`);
  else if (g.status === "aborted") alertMsg("warn", `Grasp aborted: ${reason(g)}`);
  else if (g.status === "succeeded" && ["placed back", "released"].includes(g.step)) {
    alertMsg("ok", `Object ${g.step === "released" ? "released" : "placed back"}: the jaw is open.`);
  } else if (g.status === "succeeded") alertMsg("ok", "Grasp succeeded: the object is held.");
}
