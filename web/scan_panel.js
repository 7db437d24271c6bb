// Step 1, the scan: start one, follow its progress (frames, points, tracking), load its 2D
// view and its growing cloud into the views, and plot the tracker's vehicle estimate.

import { ApiError, fetchBinary, get, post } from "./api.js";
import { alertMsg } from "./alerts.js";
import { command } from "./commands.js";
import { forgetCoverage, loadCoverage } from "./coverage.js";
import { describe, el, enable, reason, setMsg, setText } from "./dom.js";
import { parsePly, subsample } from "./geometry.js";
import { renderPlanSummary } from "./grasp_panel.js";
import { colourByHeight } from "./image_canvas.js";
import { onScanStarted, scanRequest } from "./marking.js";
import { onScanCreated } from "./sweeps_panel.js";
import { HOLDING_WHY, NO_ROBOT, render, s } from "./state.js";
import { camera, chart, grasp } from "./widgets.js";

const MAX_VIEW_POINTS = 40000; // cloud points drawn in the 2D views
const CLOUD_REFRESH_MS = 1500; // re-read the growing cloud this often while scanning

export function renderScan({ phase, stopped, busy, may, why, replaying, holding }) {
  enable("scan", may && !busy && !stopped && !replaying && !holding && !s.pending.has("scan"),
    why || (replaying ? `${NO_ROBOT}; the recorded scans run by themselves when playback reaches them`
      : busy ? `the robot is ${phase}` : stopped ? "clear the stop first" : holding ? HOLDING_WHY : ""));
  el("speed").disabled = !may || busy;
  el("coverage-auto").disabled = !may || busy;
  const scan = s.scan;
  const scanRunning = scan?.status === "running";
  const progress = el("scan-progress");
  const p = scan ? scan.progress : 0;
  if (Number(progress.value) !== p) progress.value = p;
  setText(el("scan-frames"), scan ? `${scan.frames} / ${scan.frames_received}` : "–");
  setText(el("scan-points"), scan ? String(scan.points) : "–");
  setText(el("scan-track"), !scanRunning ? "–" : s.lostFrames ? `LOST ${s.lostFrames}` : "locked");
  el("scan-track").className = s.lostFrames && scanRunning ? "bad" : "";
  renderScanMessage(scan);
  if (holding && !busy) setMsg("scan-msg", `Scan is off: ${HOLDING_WHY}.`, "warn");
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

// Progress events come faster than reads: one read at a time per scan, and one more after
// it when an event asked meanwhile (so the last read is never older than the last event).
let scanLoading = null;
let scanAgain = false;

export async function loadScan(id) {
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
  loadCoverage(scan);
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
  chart.setScan(scan.started_robot_s ?? null, trackerEstimate(scan));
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

/**
 * The tracker's estimate of the vehicle in the world, as the console computes it
 * (`trajectory_world`: robot time [s], x, y [m], yaw [rad]). None without it: the page does
 * not redo the console's frame maths.
 */
function trackerEstimate(scan) {
  if (!Array.isArray(scan.trajectory_world)) return [];
  return scan.trajectory_world.map((p) => ({ t: p.t, x: p.x, y: p.y, yaw: p.yaw }));
}

/** The `scan_progress` event: the newest scan's counters, status and error. */
export function onScanProgress(e) {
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

/** The `scan_frame` event: one processed frame's overlays (peaks, template, tracking). */
export function onScanFrame(e) {
  if (!s.scan || s.scan.id !== e.id || s.scan.status !== "running") return;
  s.lostFrames = e.converged ? 0 : s.lostFrames + 1;
  camera.scanFrame = e;
}

/** The scene was rebuilt: the last scan, its overlays, cloud, grasp points and plan saw
 * another scene, so they go (the scans stay on the console). */
export function forgetScan() {
  s.scan = null;
  s.grasp = null;
  s.planError = "";
  s.lostFrames = 0;
  s.viewFor = null;
  s.cloudFor = null;
  camera.scanFrame = null;
  camera.cloud = null;
  grasp.setScan(null, null);
  forgetCoverage();
  chart.setScan(null, []);
  setMsg("exec-msg", "");
  renderPlanSummary();
  render();
}

/** The sweep speed's default, unit and label, for the robot's sweep joint (GET /api/ui, /api/robot). */
export function setUpScan(ui, robot) {
  const joint = robot.joints.find((j) => j.name === robot.sweep_joint);
  const unit = `${joint?.type === "prismatic" ? "m" : "rad"}/s`;
  el("speed").value = String(ui.scan_speed);
  el("speed").setAttribute("aria-label", `Sweep speed (${unit})`);
  setText(el("speed-unit"), unit);
  el("speed-field").title = `${robot.sweep_joint} speed during the sweep (${ui.sweep_from} to ${ui.sweep_to} ${unit.slice(0, -2)})`;
}

async function startScan() {
  const speed = Number(el("speed").value);
  const body = { ...(Number.isFinite(speed) && speed > 0 ? { speed } : {}), ...scanRequest() };
  const r = await command("scan", "scan-msg", () => post("/api/scans", body));
  if (!r) return;
  onScanCreated(r);
  onScanStarted();
  loadScan(r.id);
}

export function wireScan() {
  el("scan").addEventListener("click", startScan);
}
