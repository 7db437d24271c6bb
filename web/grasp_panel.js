// Step 2, the grasp points and the plan: p1 and p2 clicked on the grasp view (or picked in the
// 3D view, or taken from the console's suggestions), the plan asked for and summarised, and the
// 2D / 3D tabs of the grasp view.

import { post } from "./api.js";
import { alertMsg } from "./alerts.js";
import { takeControl } from "./commands.js";
import { describe, el, enable, setMsg, setText, show } from "./dom.js";
import { mayCommand, render, s } from "./state.js";
import { grasp } from "./widgets.js";

const SUGGESTIONS = 5; // how many to ask for

export function renderGraspPoints({ phase, busy, may, why, scanUsable }) {
  grasp.setEnabled(Boolean(may && scanUsable && !busy));
  // Asking commands nothing: viewers may too; taking one is picking the points.
  enable("suggest", s.authed && scanUsable && !busy && !s.pending.has("suggest"),
    !s.authed ? "no valid token" : !scanUsable ? "needs a finished scan with points" : busy ? `the robot is ${phase}` : "");
  const list = el("suggestions");
  if (list.dataset.scan && list.dataset.scan !== (s.scan?.id ?? "")) renderSuggestions(); // another scan's
  for (const b of list.querySelectorAll("button")) {
    const on = Boolean(may && scanUsable && !busy);
    if (b.disabled === on) b.disabled = !on;
    b.title = on ? "take these two points (still draggable)" : why || (busy ? `the robot is ${phase}` : "");
    b.classList.toggle("picked", Number(b.dataset.rank) === grasp.picked);
  }
  const [p1, p2] = [grasp.p1, grasp.p2];
  setText(el("p1"), p1 ? `${p1[0].toFixed(0)}, ${p1[1].toFixed(0)}` : "–");
  setText(el("p2"), p2 ? `${p2[0].toFixed(0)}, ${p2[1].toFixed(0)}` : "–");
  enable("clear-points", Boolean(p1) && may && !busy);
  el("slab").disabled = !may || busy;
  enable("plan", may && scanUsable && p1 && p2 && !busy && !s.pending.has("plan"),
    why || (!scanUsable ? "needs a finished scan with points" : !(p1 && p2) ? "click p1 and p2 first" : busy ? `the robot is ${phase}` : ""));
  renderHint(s.scan, scanUsable, may);
}

function renderHint(scan, usable, may) {
  let text = "";
  if (!scan) text = "";
  else if (scan.status === "running") text = "view from the sweep's start; the cloud grows as the stripe sweeps";
  else if (!usable) text = scan.points ? "loading the scan…" : "this scan has no points: scan again";
  else if (!may) text = "watching: another console picks the grasp";
  else if (s.phase === "executing") text = "executing this plan: points locked";
  else if (s.phase === "stopped") text = "stopped: clear the stop, then plan again";
  else if (!grasp.p1) text = "click p1 on one side of the object, or Suggest grasps";
  else if (!grasp.p2) text = "click p2 on the other side";
  else text = "drag a point to adjust, then Plan grasp";
  setText(el("grasp-hint"), text);
  show("grasp-empty", !grasp.bitmap);
  setText(el("grasp-scan"), scan ? `scan ${scan.id}` : "no scan yet");
}

/** The plan's facts beside the button, or why there is no plan. */
export function renderPlanSummary() {
  const g = s.grasp;
  const box = el("plan-summary");
  setMsg("plan-msg", s.planError, s.planError ? "bad" : "");
  if (!g) {
    box.hidden = true;
    return;
  }
  box.hidden = false;
  box.innerHTML = "";
  for (const [k, v] of planFacts(g, false)) {
    const row = document.createElement("div");
    row.innerHTML = "<span></span><b></b>";
    row.firstChild.textContent = k;
    row.lastChild.textContent = v;
    box.append(row);
  }
}

/** A plan as [label, text] rows: the summary's, or (`full`) the approval's. */
export function planFacts(g, full) {
  const [x, y, z] = g.grasp.position;
  const ik = g.ik;
  const nav = s.telemetry?.vehicle;
  const vp = g.vehicle_pose;
  const facts = [
    ["grasp at", `${x.toFixed(3)}, ${y.toFixed(3)}, ${z.toFixed(3)} m`],
    ["depth · object width", `${(1000 * g.depth_m).toFixed(0)} mm · ${(1000 * g.object_width_m).toFixed(0)} mm`],
    ["points used", String(g.points_used)],
    ["IK", `${ik.converged ? "converged" : "NOT converged"} · ${(1000 * ik.position_error_m).toFixed(2)} mm · ${(ik.orientation_error_rad * 180 / Math.PI).toFixed(2)}°`],
  ];
  if (nav && vp) {
    const d = Math.hypot(vp.x - nav.x, vp.y - nav.y, vp.z - nav.z);
    const dyaw = Math.atan2(Math.sin(vp.yaw - nav.yaw), Math.cos(vp.yaw - nav.yaw));
    facts.push(["vehicle move", `${(1000 * d).toFixed(0)} mm · ${(dyaw * 180 / Math.PI).toFixed(1)}° yaw`]);
  }
  if (full) {
    facts.push(["vehicle target", `${vp.x.toFixed(3)}, ${vp.y.toFixed(3)}, ${vp.z.toFixed(3)} m · ${(vp.yaw * 180 / Math.PI).toFixed(1)}°`]);
    facts.push(["arm", Object.entries(g.arm_joints).map(([n, v]) => `${n} ${v.toFixed(2)}`).join(" · ")]);
    facts.push(["IK iterations", String(ik.iterations)]);
    facts.push(["slab", `${(1000 * g.width_m).toFixed(0)} mm`]);
  }
  return facts;
}

/** The suggestions of this page's scan, listed best first with their score and reason. */
export function renderSuggestions() {
  const list = el("suggestions");
  const mine = s.suggestions && s.scan && s.suggestions.scanId === s.scan.id ? s.suggestions : null;
  list.innerHTML = "";
  list.hidden = !mine || mine.list.length === 0;
  list.dataset.scan = mine ? mine.scanId : "";
  if (mine?.error) setMsg("suggest-msg", mine.error, "bad");
  else if (mine && mine.list.length === 0) setMsg("suggest-msg", `Nothing to suggest: ${mine.reason}`, "warn");
  else setMsg("suggest-msg", "");
  if (!mine) return;
  mine.list.forEach((g, i) => {
    const item = document.createElement("li");
    const button = document.createElement("button");
    button.type = "button";
    button.className = `suggestion${grasp.picked === i ? " picked" : ""}`;
    button.dataset.rank = String(i);
    button.setAttribute("aria-label", `Suggestion ${i + 1}: score ${g.score.toFixed(2)}`);
    button.innerHTML = "<span class=\"rank\"></span><b></b><span class=\"why\"></span>";
    button.children[0].textContent = String(i + 1);
    button.children[1].textContent = g.score.toFixed(2);
    button.children[2].textContent = `${(100 * g.object_width_m).toFixed(0)} cm · ${g.why}`;
    button.addEventListener("click", () => pickSuggestion(i));
    item.append(button);
    list.append(item);
  });
  render();
}

async function suggestGrasps() {
  const scanId = s.scan.id;
  s.pending.add("suggest");
  render();
  try {
    const r = await post(`/api/scans/${scanId}/suggestions`, { k: SUGGESTIONS });
    if (!s.scan || s.scan.id !== scanId) return; // a newer scan came meanwhile
    s.suggestions = { scanId, list: r.suggestions, reason: r.reason, error: "" };
    grasp.setSuggestions(r.suggestions);
  } catch (err) {
    s.suggestions = { scanId, list: [], reason: null, error: `No suggestions: ${describe(err)}` };
    grasp.setSuggestions([]);
  } finally {
    s.pending.delete("suggest");
    renderSuggestions();
  }
}

/** Suggestion `i` becomes p1 and p2, with its slab; then plan as usual. */
function pickSuggestion(i) {
  const g = s.suggestions.list[i];
  el("slab").value = String(Number((1000 * g.slab_width_m).toFixed(3)));
  grasp.pickSuggestion(i);
  renderSuggestions();
}

async function planGrasp() {
  const width = Number(el("slab").value) / 1000;
  const body = { scan_id: s.scan.id, p1: grasp.p1, p2: grasp.p2 };
  if (Number.isFinite(width) && width > 0) body.width_m = width;
  s.planError = "";
  s.pending.add("plan");
  render();
  try {
    if (s.holder === null) await takeControl();
    const g = await post("/api/grasps", body);
    s.grasp = g;
    grasp.setPlan(g);
  } catch (err) {
    // A refused plan: say why in words, next to the button (422 carries the reason).
    s.planError = `No plan: ${describe(err)}`;
    s.grasp = null;
    grasp.setPlan(null);
  } finally {
    s.pending.delete("plan");
    renderPlanSummary();
    render();
  }
}

/** The `pick_3d` event: p1 and p2 picked in the 3D view, for this page's scan. */
export function onPick3d(m) {
  if (s.scan && m.scan_id === s.scan.id && mayCommand()) {
    grasp.setPoints(m.p1, m.p2);
    showTab("2d");
    alertMsg("ok", "p1 and p2 picked in the 3D view.");
  }
}

function showTab(which) {
  const three = which === "3d";
  el("tab-2d").setAttribute("aria-pressed", String(!three));
  el("tab-3d").setAttribute("aria-pressed", String(three));
  show("grasp-frame", !three);
  show("viewer-frame", three);
  if (!three) {
    // Unloaded when hidden: a 3D view drawing in software takes the CPU from the camera.
    if (el("viewer").src !== "about:blank") el("viewer").src = "about:blank";
    grasp.view.layout();
    return;
  }
  const v = s.ui?.viewer;
  if (!v) return;
  // Through the console's own port and origin, behind the same token: the console set the
  // 3D view's cookie (HttpOnly, for /viser only) when this page opened with ?token=.
  const url = new URL(v.url, window.location.href).href;
  el("viewer-link").href = url;
  show("viewer-link", true);
  show("viewer-note", false);
  if (el("viewer").src !== url) el("viewer").src = url;
}

/** A 3D view that did not load (its cookie refused: the page opened without a valid token)
 * says so instead of showing the console's JSON error. */
function onViewerLoad() {
  const frame = el("viewer");
  if (frame.src === "about:blank") return;
  const doc = frame.contentDocument;
  if (!doc || doc.getElementById("root")) return; // viser's client
  let why = doc.body?.textContent ?? "";
  try { why = JSON.parse(why).error.message; } catch { /* not the console's JSON error */ }
  setText(el("viewer-note"), `The 3D view did not load: ${why}`);
  show("viewer-note", true);
}

export function wireGraspPanel() {
  el("plan").addEventListener("click", planGrasp);
  el("clear-points").addEventListener("click", () => grasp.setPoints(null, null));
  el("suggest").addEventListener("click", suggestGrasps);
  el("tab-2d").addEventListener("click", () => showTab("2d"));
  el("tab-3d").addEventListener("click", () => showTab("3d"));
  el("viewer").addEventListener("load", onViewerLoad);
  el("ov-grasp-cloud").addEventListener("change", (e) => { grasp.showCloud = e.target.checked; grasp.draw(); });
}
