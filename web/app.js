// The operator page: live camera, scan, grasp picking and planning, approval, e-stop, manual
// commands and telemetry, over the REST API and the websocket. Authenticated by the ?token=
// of the page's own URL; this page is one client of the control lease (see api.js).

import { ApiError, clientId, fetchBinary, get, post, socketUrl, token } from "./api.js";
import { DriftChart } from "./chart.js";
import { invertRigid, multiply, parsePly, rotZ, subsample, vehicleTransform, yawOf } from "./geometry.js";
import { CameraView, GraspView, colourByHeight } from "./views.js";

const el = (id) => document.getElementById(id);
const RETRY_MS = [500, 1000, 2000, 4000];
const STALE_MS = 1500; // telemetry older than this marks the link as stalled
const BUSY = new Set(["scanning", "executing"]);
const MAX_VIEW_POINTS = 40000; // cloud points drawn in the 2D views
const CLOUD_REFRESH_MS = 1500; // re-read the growing cloud this often while scanning
const EXEC_STEPS = [["pre_grasp", "Pre-grasp"], ["approach", "Approach"], ["close", "Close jaw"], ["lift", "Lift"]];
// A put-down's steps, by its mode (POST /api/grasps/{id}/place).
const PUT_DOWN_STEPS = {
  place: [["lower", "Lower"], ["open", "Open jaw"], ["rise", "Rise"], ["stow", "Stow arm"]],
  release: [["open", "Open jaw"], ["stow", "Stow arm"]],
};
const HOLDING_WHY = "the jaw holds an object: put it down first (Place back or Release here) or open the jaw";
const MAX_ALERTS = 6;
const LATE_FRAME_MS = 500; // a frame older than this when drawn is flagged

const s = {
  authed: false,
  socketOpen: false,
  lastTelemetryMs: 0,
  telemetry: null,
  phase: null,
  holder: null,
  ui: null,
  cam: null,
  scan: null, // the newest scan (GET /api/scans/{id})
  viewFor: null, // scan id whose 2D view is loaded
  cloudFor: null,
  cloudAt: 0,
  cloudLoading: false,
  grasp: null, // the newest plan on the newest scan
  planError: "",
  pending: new Set(), // commands in flight
  lostFrames: 0,
  diskLow: false, // the data disk was below its free-space floor at the last telemetry
};

const camera = new CameraView(el("camera"));
const grasp = new GraspView(el("grasp"), () => render());
const chart = new DriftChart(el("chart"));

// --- small helpers -----------------------------------------------------------------------

function fixed(value, digits) {
  return Number.isFinite(value) ? value.toFixed(digits) : "–";
}

function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}

function enable(id, on, why = "") {
  const b = el(id);
  const disabled = !on;
  if (b.disabled !== disabled) b.disabled = disabled;
  if (b.title !== why && !b.dataset.fixedTitle) b.title = why;
}

function show(id, on) {
  const node = el(id);
  const hidden = !on;
  if (node.hidden !== hidden) node.hidden = hidden;
}

function setMsg(id, text, level = "") {
  const node = el(id);
  setText(node, text);
  node.className = `msg ${level}`;
}

function describe(err) {
  if (err instanceof ApiError) return err.message;
  return `no answer from the console (${err.message ?? err})`;
}

function alertMsg(level, text) {
  const list = el("alerts");
  const first = list.firstElementChild;
  if (first && first.dataset.text === text) return;
  const item = document.createElement("li");
  item.className = `alert alert-${level}`;
  item.dataset.text = text;
  const time = new Date().toLocaleTimeString([], { hour12: false });
  item.innerHTML = "<time></time> <span></span>";
  item.firstChild.textContent = time;
  item.lastChild.textContent = text;
  list.prepend(item);
  while (list.children.length > MAX_ALERTS) list.lastElementChild.remove();
}

const mine = () => s.holder === clientId;
const mayCommand = () => s.authed && (s.holder === null || mine());

// --- rendering ---------------------------------------------------------------------------

let renderQueued = false;
function render() {
  if (renderQueued) return;
  renderQueued = true;
  window.requestAnimationFrame(() => {
    renderQueued = false;
    renderNow();
  });
}

function renderNow() {
  const phase = s.phase ?? "–";
  const phaseEl = el("phase");
  setText(phaseEl, phase);
  if (phaseEl.dataset.phase !== phase) phaseEl.dataset.phase = phase;
  const stopped = phase === "stopped";
  const busy = BUSY.has(phase);
  show("stop-state", stopped);
  document.body.classList.toggle("is-stopped", stopped);

  // The control lease.
  const other = s.holder !== null && !mine();
  setText(el("control-text"), !s.authed ? "–" : mine() ? "You have control"
    : other ? `Console ${s.holder.slice(0, 8)} has control` : "Nobody has control");
  el("control-text").className = `control-text ${mine() ? "ok" : other ? "warn" : ""}`;
  show("take", !mine());
  show("release", mine());
  enable("take", s.authed && s.holder === null && !s.pending.has("take"),
    other ? "another console has control; it ends when they release it or 5 s after their page closes" : "");
  enable("release", !s.pending.has("release"));
  show("readonly", s.authed && other);
  setText(el("readonly-text"), other
    ? `console ${s.holder.slice(0, 8)} has control; this page can take it once released (or 5 s after that page closes). Stop works from here.`
    : "");

  const may = mayCommand();
  const why = !s.authed ? "no valid token" : !may ? "another console has control" : "";
  const scan = s.scan;
  const scanRunning = scan?.status === "running";
  const scanUsable = scan && !scanRunning && scan.points > 0 && scan.T_world_camera && s.viewFor === scan.id;
  // A replay has no robot to command: the console refuses scans, approvals and manual moves.
  const replaying = Boolean(s.telemetry?.replay);
  const noRobot = "replaying a recording: there is no robot to command";
  renderReplay();

  // The sim's scene (sim only)
  show("sim-scene", s.telemetry?.driver.kind === "sim" && Boolean(s.ui?.sim));
  enable("reset-scene", may && !busy && !stopped && !s.pending.has("reset-scene"),
    why || (busy ? `the robot is ${phase}: abort it first` : stopped ? "clear the stop first"
      : "rebuild the scene: the robot starts over and the console is idle again"));

  // 1 Scan
  // What the jaw holds hides the floor the scan tracks: it is put down first.
  const holding = Boolean(s.telemetry?.holding);
  enable("scan", may && !busy && !stopped && !replaying && !holding && !s.pending.has("scan"),
    why || (replaying ? `${noRobot}; the recorded scans run by themselves when playback reaches them`
      : busy ? `the robot is ${phase}` : stopped ? "clear the stop first" : holding ? HOLDING_WHY : ""));
  enable("abort", may && busy && !s.pending.has("abort"), why || (busy ? "" : "nothing is running"));
  enable("clear", may && stopped && !s.pending.has("clear"), why);
  el("speed").disabled = !may || busy;
  const progress = el("scan-progress");
  const p = scan ? scan.progress : 0;
  if (Number(progress.value) !== p) progress.value = p;
  setText(el("scan-frames"), scan ? `${scan.frames} / ${scan.frames_received}` : "–");
  setText(el("scan-points"), scan ? String(scan.points) : "–");
  setText(el("scan-track"), !scanRunning ? "–" : s.lostFrames ? `LOST ${s.lostFrames}` : "locked");
  el("scan-track").className = s.lostFrames && scanRunning ? "bad" : "";
  renderScanMessage(scan);
  if (holding && !busy) setMsg("scan-msg", `Scan is off: ${HOLDING_WHY}.`, "warn");

  // 2 Grasp points and plan
  grasp.setEnabled(Boolean(may && scanUsable && !busy));
  const [p1, p2] = [grasp.p1, grasp.p2];
  setText(el("p1"), p1 ? `${p1[0].toFixed(0)}, ${p1[1].toFixed(0)}` : "–");
  setText(el("p2"), p2 ? `${p2[0].toFixed(0)}, ${p2[1].toFixed(0)}` : "–");
  enable("clear-points", Boolean(p1) && may && !busy);
  el("slab").disabled = !may || busy;
  enable("plan", may && scanUsable && p1 && p2 && !busy && !s.pending.has("plan"),
    why || (!scanUsable ? "needs a finished scan with points" : !(p1 && p2) ? "click p1 and p2 first" : busy ? `the robot is ${phase}` : ""));
  renderHint(scan, scanUsable, may);

  // 3 Execute
  const g = s.grasp;
  const approvable = g && g.status === "planned" && phase === "planned";
  enable("approve", may && approvable && !replaying && !s.pending.has("approve"),
    why || (replaying ? `${noRobot}: plans can be made, not executed` : !g ? "plan a grasp first" : g.status !== "planned" ? `the plan is ${g.status}` : phase !== "planned" ? `the robot is ${phase}` : ""));
  renderExecution(g);

  // Manual
  const manualOk = may && !busy && !stopped && !replaying;
  for (const id of ["jaw-open", "jaw-close", "stow", "jog-minus", "jog-plus"]) {
    enable(id, manualOk && !s.pending.has(id),
      why || (replaying ? noRobot : busy ? `the robot is ${phase}` : stopped ? "clear the stop first" : ""));
  }

  // After a grasp: put the object down (place back, release), or stow with it.
  const pd = putDownOf(g);
  show("put-down", Boolean(g && g.status !== "planned"
    && (holding || (g.status === "succeeded" && !pd) || (pd && g.status === "executing"))));
  const putWhy = why || (replaying ? noRobot : busy ? `the robot is ${phase}` : stopped ? "clear the stop first"
    : !holding ? "the jaw holds nothing" : "");
  enable("place-back", !putWhy && !s.pending.has("place-back"),
    putWhy || "lower it back to where it was grasped, open the jaw, rise and stow the arm");
  enable("release-here", !putWhy && !s.pending.has("release-here"), putWhy || "open the jaw here, above the floor, and stow the arm");
  enable("exec-stow", manualOk && !s.pending.has("exec-stow"),
    why || (replaying ? noRobot : busy ? `the robot is ${phase}` : stopped ? "clear the stop first" : "fold the arm up, holding the object"));
}

/** A replay says so (banner, camera title, link) and, once it has ended, what can be done. */
function renderReplay() {
  const r = s.telemetry?.replay ?? null;
  show("replay", Boolean(r));
  show("scan-note", Boolean(r));
  setText(el("camera-mode"), !r ? "live" : r.ended ? "replay ended" : "replay");
  if (!r) return;
  const name = r.recording;
  const of = Number.isFinite(r.duration_s) ? ` / ${fixed(r.duration_s, 1)}` : "";
  if (r.ended) {
    setText(el("replay-title"), "Replay ended:");
    setText(el("replay-text"), `${name} has played to its end (${fixed(r.position_s, 1)} s); no more frames will come. `
      + "Its scan stays: browse it here and in the 3D tab, and plan on it (nothing executes on a replay). "
      + `To play it again, restart the console with --driver replay --recording …/${name}.`);
    if (!camera.bitmap) setText(el("camera-empty"), "The replay has ended: no more frames will come.");
  } else {
    setText(el("replay-title"), r.paused ? "Replay paused:" : "Replay:");
    setText(el("replay-text"), `${name}, ${fixed(r.position_s, 1)}${of} s of robot time. `
      + (r.paused ? "The stop paused playback; Clear resumes it." : "The recorded scans run again by themselves when playback reaches them."));
  }
  setText(el("scan-note"), r.ended ? "The replay has ended: nothing more will run."
    : "Replay: Scan is off (there is no robot to command); the recorded scans start by themselves.");
}

function renderScanMessage(scan) {
  if (!scan) {
    setMsg("scan-msg", "");
    return;
  }
  const behind = scan.frames_received - scan.frames;
  if (scan.status === "running") {
    if (s.telemetry?.link && !s.telemetry.link.alive) setMsg("scan-msg", "Robot link lost: the scan will stop.", "bad");
    else if (behind > 5) setMsg("scan-msg", `Processing is ${behind} frames behind the camera.`, "warn");
    else setMsg("scan-msg", scan.progress > 0 ? "Sweeping…" : "Moving the arm to the sweep start…");
  } else if (scan.status === "done") {
    // A finished scan's error is what went wrong beside it (its recording: off, stopped, incomplete).
    setMsg("scan-msg", `Done: ${scan.points} points from ${scan.frames} frames.${scan.error ? ` ${scan.error}` : ""}`,
      scan.error ? "warn" : "ok");
  } else {
    setMsg("scan-msg", `Scan ${scan.status}: ${reason(scan)}`, scan.status === "failed" ? "bad" : "warn");
  }
}

function renderHint(scan, usable, may) {
  let text = "";
  if (!scan) text = "";
  else if (scan.status === "running") text = "view from the sweep's start; the cloud grows as the stripe sweeps";
  else if (!usable) text = scan.points ? "loading the scan…" : "this scan has no points: scan again";
  else if (!may) text = "watching: another console picks the grasp";
  else if (s.phase === "executing") text = "executing this plan: points locked";
  else if (s.phase === "stopped") text = "stopped: clear the stop, then plan again";
  else if (!grasp.p1) text = "click p1 on one side of the object";
  else if (!grasp.p2) text = "click p2 on the other side";
  else text = "drag a point to adjust, then Plan grasp";
  setText(el("grasp-hint"), text);
  show("grasp-empty", !grasp.bitmap);
  setText(el("grasp-scan"), scan ? `scan ${scan.id}` : "no scan yet");
}

function renderExecution(g) {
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

/** A record's error without a leading repeat of its status ("aborted: emergency stop"). */
function reason(r) {
  const text = r.error ?? "no reason given";
  return text.startsWith(`${r.status}: `) ? text.slice(r.status.length + 2) : text;
}

function renderPlanSummary() {
  const g = s.grasp;
  const box = el("plan-summary");
  if (!g) {
    box.hidden = true;
    setMsg("plan-msg", s.planError, s.planError ? "bad" : "");
    return;
  }
  setMsg("plan-msg", s.planError, s.planError ? "bad" : "");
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

function planFacts(g, full) {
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

// --- telemetry ---------------------------------------------------------------------------

function onTelemetry(t) {
  s.lastTelemetryMs = performance.now();
  const replayEnds = t.replay?.ended && s.telemetry?.replay?.ended === false;
  s.telemetry = t;
  if (replayEnds) onReplayEnded();
  const phaseChanged = t.phase !== s.phase;
  s.phase = t.phase;
  s.holder = t.control?.holder ?? null;
  setText(el("veh-x"), fixed(t.vehicle.x, 3));
  setText(el("veh-y"), fixed(t.vehicle.y, 3));
  setText(el("veh-z"), fixed(t.vehicle.z, 3));
  setText(el("veh-yaw"), fixed((t.vehicle.yaw * 180) / Math.PI, 1));
  setText(el("rtf"), fixed(t.real_time_factor, 2));
  const link = t.link ? (t.link.alive ? " · link ok" : " · LINK LOST") : "";
  setText(el("driver"), `${t.driver.kind} · ${t.driver.connected ? "connected" : "disconnected"}${link}`);
  el("driver").classList.toggle("bad", !t.driver.connected || (t.link && !t.link.alive));
  renderJoints(t.joints);
  renderDisk(t.disk);
  chart.addNav(t.robot_time_s, t.vehicle);
  if (s.ui) camera.T_world_camera = multiply(vehicleTransform(t.vehicle), s.ui.T_vehicle_camera);
  if (phaseChanged) onPhase(t.phase);
  render();
}

/** Bytes as disks count them (and recording.*_mb: 10^6 bytes a MB). */
function size(n) {
  if (!Number.isFinite(n)) return "–";
  return n >= 1e9 ? `${(n / 1e9).toFixed(1)} GB` : `${(n / 1e6).toFixed(0)} MB`;
}

// The data folder and the room left on its disk; an alert when free space falls below the
// floor (recording.min_free_mb), where the console records nothing more.
function renderDisk(d) {
  if (!d) return;
  const free = d.free_bytes ?? NaN;
  const budget = d.budget_bytes ? `, budget ${size(d.budget_bytes)}` : "";
  setText(el("disk-used"), size(d.used_bytes));
  el("disk-used").title = `${d.data_dir}: ${size(d.recordings_bytes)} of it recordings${budget}`;
  setText(el("disk-free"), d.low ? `${size(free)} · LOW` : size(free));
  el("disk-free").title = `recording stops below ${size(d.min_free_bytes)} free (recording.min_free_mb)`;
  el("disk-free").classList.toggle("bad", d.low);
  el("disk-free").classList.toggle("warn", !d.low && free < 2 * d.min_free_bytes);
  if (d.low && s.diskLow === false) {
    alertMsg("bad", `Data disk nearly full: ${size(free)} free, below the ${size(d.min_free_bytes)} floor. Scans and grasps run without recordings; free space in ${d.data_dir}.`);
  } else if (!d.low && s.diskLow) {
    alertMsg("ok", `Data disk: ${size(free)} free again; the next scan is recorded.`);
  }
  s.diskLow = d.low;
}

function renderJoints(joints) {
  const body = el("joints");
  for (const [name, rad] of Object.entries(joints)) {
    let row = body.querySelector(`tr[data-joint="${name}"]`);
    if (!row) {
      row = document.createElement("tr");
      row.dataset.joint = name;
      row.innerHTML = "<th scope=\"row\"></th><td></td><td></td>";
      row.cells[0].textContent = name;
      body.append(row);
    }
    setText(row.cells[1], fixed(rad, 3));
    setText(row.cells[2], fixed((rad * 180) / Math.PI, 1));
  }
}

function onPhase(phase) {
  // A plan made by another console shows here too.
  if (phase === "planned" && (!s.grasp || s.grasp.status !== "planned")) loadLatestGrasp();
  if (phase === "stopped") {
    closeApproval();
    alertMsg("bad", "Robot stopped (e-stop): motion halted, the jaw keeps its grip.");
  }
  if (s.grasp && ["succeeded", "failed", "aborted", "stopped", "idle"].includes(phase)) refreshGrasp(s.grasp.id);
}

// --- scans -------------------------------------------------------------------------------

// Progress events come faster than reads: one read at a time per scan, and one more after
// it when an event asked meanwhile (so the last read is never older than the last event).
let scanLoading = null;
let scanAgain = false;

async function loadScan(id) {
  if (scanLoading === id) {
    scanAgain = true;
    return;
  }
  scanLoading = id;
  try {
    do {
      scanAgain = false;
      await readScan(id);
    } while (scanAgain);
  } finally {
    scanLoading = null;
  }
}

async function readScan(id) {
  let scan;
  try {
    scan = await get(`/api/scans/${id}`);
  } catch (err) {
    alertMsg("warn", `Could not read scan ${id}: ${describe(err)}`);
    return;
  }
  const fresh = !s.scan || s.scan.id !== scan.id;
  s.scan = scan;
  if (fresh) {
    s.grasp = null;
    s.planError = "";
    s.lostFrames = 0;
    camera.scanFrame = null;
    camera.cloud = null; // a new scan: the old cloud is no longer what the camera sees
    s.cloudFor = null;
    renderPlanSummary();
  }
  grasp.setScan(scan);
  if (scan.T_world_camera && s.viewFor !== scan.id) {
    try {
      const bitmap = await createImageBitmap(await fetchBinary(`/api/scans/${scan.id}/view.jpg`));
      s.viewFor = scan.id;
      grasp.setScan(s.scan, bitmap);
    } catch (err) {
      alertMsg("warn", `Could not load the scan's view: ${describe(err)}`);
    }
  }
  if (scan.status !== "running" || performance.now() - s.cloudAt > CLOUD_REFRESH_MS) loadCloud(scan);
  chart.setScan(scan.started_robot_s ?? null, scanEstimate(scan));
  render();
}

async function loadCloud(scan) {
  if (s.cloudLoading || !scan.T_world_camera || !scan.points) return;
  if (s.cloudFor === `${scan.id}:${scan.points}` && scan.status !== "running") return;
  s.cloudLoading = true;
  s.cloudAt = performance.now();
  try {
    const ply = parsePly(await fetchBinary(`/api/scans/${scan.id}/cloud.ply`, "buffer"));
    const cloud = colourByHeight(subsample(ply, MAX_VIEW_POINTS));
    if (s.scan && s.scan.id === scan.id) {
      s.cloudFor = `${scan.id}:${scan.points}`;
      camera.cloud = cloud;
      grasp.setCloud(cloud);
    }
  } catch (err) {
    if (!(err instanceof ApiError && err.status === 404)) alertMsg("warn", `Could not load the cloud: ${describe(err)}`);
  } finally {
    s.cloudLoading = false;
  }
}

/** The tracker's estimate as vehicle poses in the world: WMV(t) = WMC0 * 0Mt * inv(VMC). */
function scanEstimate(scan) {
  if (!scan.T_world_camera || !s.ui || scan.started_robot_s === null || scan.started_robot_s === undefined) return [];
  const T_cv = invertRigid(s.ui.T_vehicle_camera);
  return scan.trajectory.map((p) => {
    const T_c0ct = rotZ(p.yaw);
    T_c0ct[0][3] = p.x;
    T_c0ct[1][3] = p.y;
    T_c0ct[2][3] = p.z;
    const T = multiply(multiply(scan.T_world_camera, T_c0ct), T_cv);
    return { t: scan.started_robot_s + p.t, x: T[0][3], y: T[1][3], yaw: yawOf(T) };
  });
}

function onScanProgress(e) {
  if (!s.scan || s.scan.id !== e.id) {
    loadScan(e.id);
    return;
  }
  Object.assign(s.scan, { status: e.status, progress: e.progress, frames: e.frames,
    frames_received: e.frames_received, points: e.points, error: e.error });
  if (e.status === "running") {
    if (!s.scan.T_world_camera || s.viewFor !== e.id || performance.now() - s.cloudAt > CLOUD_REFRESH_MS) loadScan(e.id);
  } else {
    camera.scanFrame = null; // the sweep's overlays end with it
    loadScan(e.id);
    if (e.status === "failed") alertMsg("bad", `Scan failed: ${reason(e)}`);
  }
  render();
}

function onScanFrame(e) {
  if (!s.scan || s.scan.id !== e.id || s.scan.status !== "running") return;
  s.lostFrames = e.converged ? 0 : s.lostFrames + 1;
  camera.scanFrame = e;
}

/** The scene was rebuilt: the last scan, its overlays, cloud, grasp points and plan saw
 * another scene, so they go (the scans stay on the console). */
function forgetScan() {
  s.scan = null;
  s.grasp = null;
  s.planError = "";
  s.lostFrames = 0;
  s.viewFor = null;
  s.cloudFor = null;
  camera.scanFrame = null;
  camera.cloud = null;
  grasp.setScan(null, null);
  chart.setScan(null, []);
  setMsg("exec-msg", "");
  renderPlanSummary();
  render();
}

function onSimReset(e) {
  forgetScan();
  s.phase = e.phase;
  el("scene").value = e.scene;
  el("seed").value = String(e.seed);
  alertMsg("ok", `Scene reset: ${e.scene}, seed ${e.seed}; the robot starts over.`);
  render();
}

// --- the replay ----------------------------------------------------------------------------

let replayEndSeen = false;

function onReplayEnded() {
  if (replayEndSeen) return;
  replayEndSeen = true;
  alertMsg("warn", "The replay has ended: its scan stays browsable; restart with --driver replay to play it again.");
  render();
}

// --- grasps ------------------------------------------------------------------------------

async function refreshGrasp(id) {
  try {
    const g = await get(`/api/grasps/${id}`);
    if (s.grasp && s.grasp.id !== id && s.grasp.created_utc > g.created_utc) return;
    if (s.grasp && s.grasp.id === g.id && s.grasp.status !== g.status) graspOutcome(g);
    s.grasp = g;
    grasp.setPlan(g);
    renderPlanSummary();
    render();
  } catch (err) {
    alertMsg("warn", `Could not read grasp ${id}: ${describe(err)}`);
  }
}

async function loadLatestGrasp() {
  try {
    const plan = (await get("/api/grasps")).filter((g) => s.scan && g.scan_id === s.scan.id).at(-1);
    if (plan && (!s.grasp || s.grasp.id !== plan.id)) {
      s.grasp = plan;
      s.planError = "";
      grasp.setPlan(plan);
      renderPlanSummary();
      render();
    }
  } catch (err) {
    alertMsg("warn", `Could not read the plans: ${describe(err)}`);
  }
}

function onGraspProgress(e) {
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

// --- commands ----------------------------------------------------------------------------

async function takeControl() {
  const c = await post("/api/control/take");
  s.holder = c.holder;
  render();
}

/** Run a robot command: take control first if nobody holds it; say what went wrong. */
async function command(name, msgId, fn) {
  if (s.pending.has(name)) return undefined;
  s.pending.add(name);
  render();
  try {
    if (s.holder === null) await takeControl();
    const result = await fn();
    if (msgId) setMsg(msgId, "");
    return result;
  } catch (err) {
    const text = describe(err);
    if (msgId) setMsg(msgId, text, "bad");
    alertMsg("bad", text);
    return undefined;
  } finally {
    s.pending.delete(name);
    render();
  }
}

async function emergencyStop() {
  closeApproval();
  try {
    const r = await post("/api/stop");
    s.phase = r.phase;
    render();
  } catch (err) {
    alertMsg("bad", `STOP NOT CONFIRMED: ${describe(err)}`);
  }
}

async function startScan() {
  const speed = Number(el("speed").value);
  const body = Number.isFinite(speed) && speed > 0 ? { speed } : {};
  const r = await command("scan", "scan-msg", () => post("/api/scans", body));
  if (r) loadScan(r.id);
}

async function abort() {
  const phase = s.phase;
  await command("abort", null, async () => {
    if (phase === "scanning") {
      const id = s.scan?.status === "running" ? s.scan.id : (await get("/api/scans")).at(-1)?.id;
      return post(`/api/scans/${id}/abort`);
    }
    const id = s.grasp?.status === "executing" ? s.grasp.id
      : (await get("/api/grasps")).filter((g) => g.status === "executing").at(-1)?.id;
    return post(`/api/grasps/${id}/abort`);
  });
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

function closeApproval() {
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

function manual(name, path, body) {
  return command(name, "manual-msg", () => post(path, body));
}

async function resetScene() {
  const seed = Number(el("seed").value);
  if (!Number.isInteger(seed) || seed < 0) {
    setMsg("scene-msg", "The seed must be a whole number, 0 or more.", "bad");
    return;
  }
  const scene = el("scene").value;
  const r = await command("reset-scene", "scene-msg", () => post("/api/sim/reset", { seed, scene }));
  if (r) {
    // The console's `sim_reset` event does the same for every page; this one need not wait for it.
    forgetScan();
    setMsg("scene-msg", `Reset: ${r.scene}, seed ${r.seed}.`, "ok");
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

function jog(sign) {
  const step = Math.min(Math.abs(Number(el("jog-step").value) || 0.05), s.ui?.max_jog_rad ?? 0.2);
  manual(sign > 0 ? "jog-plus" : "jog-minus", "/api/arm/jog", { joint: el("jog-joint").value, delta_rad: sign * step });
}

// --- the 3D view -------------------------------------------------------------------------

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
  const loopback = (h) => ["127.0.0.1", "localhost", "::1", "[::1]"].includes(h);
  const host = loopback(v.host) ? window.location.hostname : v.host;
  const url = `http://${host === "0.0.0.0" ? window.location.hostname : host}:${v.port}/`;
  el("viewer-link").href = url;
  show("viewer-link", true);
  if (loopback(v.host) && !loopback(window.location.hostname)) {
    setText(el("viewer-note"), `The 3D view listens on ${v.host}:${v.port} only (it has no authentication): open it on the console's machine.`);
    show("viewer-note", true);
    return;
  }
  // Embedded under the other loopback name, the 3D view is another site to the browser, so
  // it gets a renderer process of its own: its drawing (in software on a console without a
  // GPU) then cannot hold up this page's camera and telemetry.
  const page = window.location.hostname;
  const other = { "127.0.0.1": "localhost", localhost: "127.0.0.1" }[page];
  const embedded = loopback(v.host) && other ? `http://${other}:${v.port}/` : url;
  if (el("viewer").src !== embedded) el("viewer").src = embedded;
}

// --- the websocket -----------------------------------------------------------------------

let attempt = 0;
let decoding = false;
let waiting = null;
const shownAt = [];

// One frame decodes at a time and only the newest waits; each drawn frame is acknowledged,
// which lets the console send the next (so a busy page gets fewer frames, never old ones).
function showFrame(blob, meta, ws) {
  if (decoding) {
    waiting = { blob, meta, ws };
    return;
  }
  decoding = true;
  createImageBitmap(blob)
    .then((bitmap) => {
      camera.setBitmap(bitmap);
      el("camera-empty").hidden = true;
      frameStats(meta);
    })
    .catch(() => {}) // a corrupt frame: the next one replaces it
    .finally(() => {
      decoding = false;
      if (ws.readyState === WebSocket.OPEN) ws.send("ack");
      if (waiting) {
        const next = waiting;
        waiting = null;
        showFrame(next.blob, next.meta, next.ws);
      }
    });
}

function frameStats(meta) {
  const now = performance.now();
  shownAt.push(now);
  while (shownAt.length && now - shownAt[0] > 2000) shownAt.shift();
  if (shownAt.length > 1) setText(el("frame-fps"), fixed((1000 * (shownAt.length - 1)) / (now - shownAt[0]), 1));
  if (!meta) return;
  const age = Date.now() - meta.wall_s * 1000;
  setText(el("frame-seq"), String(meta.seq));
  setText(el("frame-stamp"), fixed(meta.stamp_s, 2));
  setText(el("frame-age"), fixed(age, 0));
  // A delayed picture is said so: the operator must not take an old view for the present.
  const late = age > LATE_FRAME_MS;
  if (el("frame-age").classList.contains("bad") !== late) {
    el("frame-age").classList.toggle("bad", late);
    if (late) alertMsg("warn", `The camera picture is ${(age / 1000).toFixed(1)} s old (slow link or busy machine).`);
  }
  el("camera").dataset.seq = String(meta.seq);
  document.dispatchEvent(new CustomEvent("seagrasp:frame", { detail: { seq: meta.seq, ageMs: age } }));
}

function setLink(state, text) {
  const link = el("link");
  const cls = `pill pill-${state}`;
  if (link.className !== cls) link.className = cls;
  setText(link, text);
}

function openSocket() {
  const ws = new WebSocket(socketUrl());
  ws.binaryType = "blob";
  let frameMeta = null;
  ws.onopen = () => {
    attempt = 0;
    s.socketOpen = true;
    setLink(...liveLink());
  };
  ws.onmessage = (event) => {
    if (typeof event.data !== "string") {
      showFrame(event.data, frameMeta, ws);
      frameMeta = null;
      return;
    }
    const m = JSON.parse(event.data);
    switch (m.type) {
      case "frame": frameMeta = m; break;
      case "telemetry": onTelemetry(m); break;
      case "control": s.holder = m.holder; render(); break;
      case "scan_progress": onScanProgress(m); break;
      case "scan_frame": onScanFrame(m); break;
      case "grasp_progress": onGraspProgress(m); break;
      case "sim_reset": onSimReset(m); break;
      case "replay_ended":
        if (s.telemetry?.replay) Object.assign(s.telemetry.replay, { ended: true, position_s: m.position_s });
        onReplayEnded();
        break;
      case "stop": s.phase = m.stopped ? "stopped" : "idle"; render(); break;
      case "pick_3d":
        if (s.scan && m.scan_id === s.scan.id && mayCommand()) {
          grasp.setPoints(m.p1, m.p2);
          showTab("2d");
          alertMsg("ok", "p1 and p2 picked in the 3D view.");
        }
        break;
      default: break;
    }
  };
  // A refused token also lands here; start() re-checks it over REST and says so.
  ws.onclose = () => {
    s.socketOpen = false;
    retry();
  };
}

function retry() {
  setLink("wait", "reconnecting");
  const delay = RETRY_MS[Math.min(attempt, RETRY_MS.length - 1)];
  attempt += 1;
  window.setTimeout(start, delay);
}

// While the socket is open, say whether telemetry still flows.
window.setInterval(() => {
  if (!s.socketOpen) return;
  if (performance.now() - s.lastTelemetryMs > STALE_MS) setLink("warn", "stalled");
  else if (s.telemetry && !s.telemetry.driver.connected) setLink("bad", "robot disconnected");
  else if (s.telemetry?.link && !s.telemetry.link.alive) setLink("bad", "robot link lost");
  else setLink(...liveLink());
  chart.draw();
}, 250);

/** The link pill of a working stream: live from a robot, or a replay of a recording. */
function liveLink() {
  const r = s.telemetry?.replay;
  if (!r) return ["ok", "live"];
  return r.ended ? ["warn", "replay ended"] : ["ok", "replay"];
}

// --- start -------------------------------------------------------------------------------

async function start() {
  let state;
  try {
    state = await get("/api/state");
  } catch (err) {
    if (err instanceof ApiError && err.status === 401) {
      s.authed = false;
      el("auth-error").hidden = false;
      setText(el("camera-empty"), "no camera without a valid token");
      setLink("bad", "token refused");
      render();
      return;
    }
    retry();
    return;
  }
  s.authed = true;
  el("auth-error").hidden = true;
  if (!s.ui) await setUp();
  onTelemetry(state);
  openSocket();
}

async function setUp() {
  const [ui, cam, scans, grasps] = await Promise.all([get("/api/ui"), get("/api/camera"), get("/api/scans"), get("/api/grasps")]);
  s.ui = ui;
  s.cam = cam;
  camera.setCamera(cam);
  grasp.setCamera(cam);
  el("speed").value = String(ui.scan_speed_rad_s);
  el("slab").value = String(Math.round(ui.slab_width_m * 1000));
  el("jog-step").max = String(ui.max_jog_rad);
  el("jog-joint").replaceChildren(...ui.joints.map((name) => new Option(name, name)));
  if (ui.sim) {
    el("scene").replaceChildren(...ui.sim.scenes.map((name) => new Option(name, name)));
    el("scene").value = ui.sim.scene;
    el("seed").value = String(ui.sim.seed);
  }
  const last = scans.at(-1);
  if (last) {
    await loadScan(last.id);
    const plan = grasps.filter((g) => g.scan_id === last.id).at(-1);
    if (plan) {
      s.grasp = plan;
      grasp.setPlan(plan);
      renderPlanSummary();
    }
  }
}

// --- wiring ------------------------------------------------------------------------------

el("stop").addEventListener("click", emergencyStop);
el("clear").addEventListener("click", () => command("clear", null, () => post("/api/stop/clear")));
el("abort").addEventListener("click", abort);
el("take").addEventListener("click", () => command("take", null, takeControl));
el("release").addEventListener("click", () => command("release", null, async () => {
  const c = await post("/api/control/release");
  s.holder = c.holder;
}));
el("scan").addEventListener("click", startScan);
el("plan").addEventListener("click", planGrasp);
el("clear-points").addEventListener("click", () => grasp.setPoints(null, null));
el("approve").addEventListener("click", openApproval);
el("confirm-ok").addEventListener("click", confirmApproval);
el("confirm-cancel").addEventListener("click", closeApproval);
el("confirm-backdrop").addEventListener("click", closeApproval);
el("confirm").addEventListener("keydown", (e) => { if (e.key === "Escape") closeApproval(); });
el("jaw-open").addEventListener("click", () => manual("jaw-open", "/api/jaw", { open: true }));
el("jaw-close").addEventListener("click", () => manual("jaw-close", "/api/jaw", { open: false }));
el("stow").addEventListener("click", () => manual("stow", "/api/arm/stow"));
el("place-back").addEventListener("click", () => putDown("place-back", "place"));
el("release-here").addEventListener("click", () => putDown("release-here", "release"));
el("exec-stow").addEventListener("click", () => command("exec-stow", "exec-msg", () => post("/api/arm/stow")));
el("jog-minus").addEventListener("click", () => jog(-1));
el("jog-plus").addEventListener("click", () => jog(1));
el("reset-scene").addEventListener("click", resetScene);
el("tab-2d").addEventListener("click", () => showTab("2d"));
el("tab-3d").addEventListener("click", () => showTab("3d"));
for (const [id, key] of [["ov-peaks", "peaks"], ["ov-template", "template"], ["ov-cloud", "cloud"]]) {
  el(id).addEventListener("change", (e) => { camera.overlays[key] = e.target.checked; camera.draw(); });
}
el("ov-grasp-cloud").addEventListener("change", (e) => { grasp.showCloud = e.target.checked; grasp.draw(); });
el("stop").dataset.fixedTitle = "1";
// A tall console has room for the manual commands; a small one keeps them folded away.
if (window.innerHeight >= 900) el("manual").open = true;

// Space is the e-stop from anywhere on the page, and never also presses the focused control
// (a focused Approve or Confirm must not be activated by it): the key is swallowed on its
// way down, before any element sees it, both on press and on release.
function isSpace(e) {
  return e.code === "Space" || e.key === " " || e.key === "Spacebar";
}
window.addEventListener("keydown", (e) => {
  if (!isSpace(e)) return;
  e.preventDefault();
  e.stopImmediatePropagation();
  if (!e.repeat) emergencyStop();
}, true);
for (const type of ["keyup", "keypress"]) {
  window.addEventListener(type, (e) => {
    if (!isSpace(e)) return;
    e.preventDefault();
    e.stopImmediatePropagation();
  }, true);
}

if (!token) {
  el("auth-error").hidden = false;
  setLink("bad", "no token");
  setText(el("camera-empty"), "no camera without a valid token");
} else {
  start();
}
render();
