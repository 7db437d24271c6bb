// Step 3, execution: Approve opens the plan's facts to confirm; the steps of the grasp (or of
// the put-down after it) as they run; and, with the object held, Place back, Release here, Stow.

import { post } from "./api.js";
import { command } from "./commands.js";
import { el, enable, reason, setMsg, show } from "./dom.js";
import { planFacts } from "./grasp_panel.js";
import { NO_ROBOT, render, s } from "./state.js";

const EXEC_STEPS = [["pre_grasp", "Pre-grasp"], ["approach", "Approach"], ["close", "Close jaw"], ["lift", "Lift"]];
// A put-down's steps, by its mode (POST /api/grasps/{id}/place).
const PUT_DOWN_STEPS = {
  place: [["lower", "Lower"], ["open", "Open jaw"], ["rise", "Rise"], ["stow", "Stow arm"]],
  release: [["open", "Open jaw"], ["stow", "Stow arm"]],
};

export function renderExecute({ phase, stopped, busy, may, why, replaying, holding }) {
  const g = s.grasp;
  const approvable = g && g.status === "planned" && phase === "planned";
  enable("approve", may && approvable && !replaying && !s.pending.has("approve"),
    why || (replaying ? `${NO_ROBOT}: plans can be made, not executed` : !g ? "plan a grasp first" : g.status !== "planned" ? `the plan is ${g.status}` : phase !== "planned" ? `the robot is ${phase}` : ""));
  renderSteps(g);

  // After a grasp: put the object down (place back, release), or stow with it.
  const pd = putDownOf(g);
  show("put-down", Boolean(g && g.status !== "planned"
    && (holding || (g.status === "succeeded" && !pd) || (pd && g.status === "executing"))));
  const manualOk = may && !busy && !stopped && !replaying;
  const putWhy = why || (replaying ? NO_ROBOT : busy ? `the robot is ${phase}` : stopped ? "clear the stop first"
    : !holding ? "the jaw holds nothing" : "");
  enable("place-back", !putWhy && !s.pending.has("place-back"),
    putWhy || "lower it back to where it was grasped, open the jaw, rise and stow the arm");
  enable("release-here", !putWhy && !s.pending.has("release-here"), putWhy || "open the jaw here, above the floor, and stow the arm");
  enable("exec-stow", manualOk && !s.pending.has("exec-stow"),
    why || (replaying ? NO_ROBOT : busy ? `the robot is ${phase}` : stopped ? "clear the stop first" : "fold the arm up, holding the object"));
}

function renderSteps(g) {
  const list = el("exec-steps");
  const active = g && g.status !== "planned";
  if (!active) {
    if (list.childElementCount) list.replaceChildren();
    if (!s.pending.has("approve")) setMsg("exec-msg", g?.status === "planned" ? "Plan ready: approve to execute." : "");
    return;
  }
  const pd = putDownOf(g);
  const steps = pd ? PUT_DOWN_STEPS[pd.mode] ?? PUT_DOWN_STEPS.place : EXEC_STEPS;
  const at = steps.findIndex(([key]) => key === g.step);
  const html = steps.map(([key, label], i) => {
    let st = "todo";
    if (g.status === "succeeded" || i < at) st = "done";
    else if (i === at) st = g.status === "executing" ? "now" : "halted";
    return `<li class="${st}" data-step="${key}">${label}</li>`;
  }).join("");
  if (list.innerHTML !== html) list.innerHTML = html;
  if (g.status === "executing") {
    setMsg("exec-msg", `${pd ? "Putting down" : "Executing"}: ${(steps[at] ?? [g.step, g.step ?? "starting"])[1]}…`);
  } else if (g.status === "succeeded") setMsg("exec-msg", outcomeText(g, pd), "ok");
  else setMsg("exec-msg", `${pd ? "Put-down" : "Grasp"} ${g.status}: ${reason(g)}`, g.status === "failed" ? "bad" : "warn");
}

/** The last put-down in a grasp's steps ({mode}), or null before any. */
function putDownOf(g) {
  const start = g?.steps?.findLast?.((st) => st.step === "put_down");
  return start ? { mode: start.mode ?? "place" } : null;
}

function outcomeText(g, pd) {
  if (pd) {
    return `${g.step === "released" ? "Released" : "Placed back"}: the jaw is open and the arm stowed; scan again when ready.`;
  }
  // A lift that a heavy load slowed says how far it got.
  return g.step && g.step !== "done" ? `Grasp succeeded: the object is held (${g.step}).` : "Grasp succeeded: the object is held.";
}

function openApproval() {
  const g = s.grasp;
  if (!g) return;
  const table = el("confirm-table");
  table.innerHTML = "";
  for (const [k, v] of planFacts(g, true)) {
    const row = table.insertRow();
    const th = document.createElement("th");
    th.scope = "row";
    th.textContent = k;
    row.append(th);
    row.insertCell().textContent = v;
  }
  // Not modal: the top bar (Stop, Abort) stays live above the backdrop while it is open.
  el("confirm-backdrop").hidden = false;
  el("confirm").show();
  el("confirm-cancel").focus();
}

export function closeApproval() {
  el("confirm-backdrop").hidden = true;
  if (el("confirm").open) el("confirm").close();
}

async function confirmApproval() {
  const g = s.grasp;
  closeApproval();
  if (!g) return;
  const r = await command("approve", "exec-msg", () => post(`/api/grasps/${g.id}/approve`));
  if (r) {
    s.grasp = r;
    render();
  }
}

async function putDown(name, mode) {
  const g = s.grasp;
  if (!g) return;
  const r = await command(name, "exec-msg", () => post(`/api/grasps/${g.id}/place`, { mode }));
  if (r) {
    s.grasp = r;
    render();
  }
}

export function wireExecute() {
  el("approve").addEventListener("click", openApproval);
  el("confirm-ok").addEventListener("click", confirmApproval);
  el("confirm-cancel").addEventListener("click", closeApproval);
  el("confirm-backdrop").addEventListener("click", closeApproval);
  el("confirm").addEventListener("keydown", (e) => { if (e.key === "Escape") closeApproval(); });
  el("place-back").addEventListener("click", () => putDown("place-back", "place"));
  el("release-here").addEventListener("click", () => putDown("release-here", "release"));
  el("exec-stow").addEventListener("click", () => command("exec-stow", "exec-msg", () => post("/api/arm/stow")));
}
