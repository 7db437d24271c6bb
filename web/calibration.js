// The laser's calibration beside the scan: the one in use and its age (GET
// /api/calibration/laser, 404 before any attempt: the kinematic model), and Calibrate, which
// starts a self-calibration (POST, phase `calibrating`, stopped by Abort like a scan).

import { ApiError, get, post } from "./api.js";
import { alertMsg } from "./alerts.js";
import { command } from "./commands.js";
import { describe, el, enable, fixed, setMsg, setText } from "./dom.js";
import { HOLDING_WHY, NO_ROBOT, render, s } from "./state.js";

const PATH = "/api/calibration/laser";
// Re-read this often even without a phase change: a CLI or another page may change it.
const REFRESH_MS = 15000;

/** How long ago an ISO UTC time was, in words ("40 s ago", "12 min ago", "3 h ago", "2 d ago"). */
export function ageText(isoUtc, nowMs = Date.now()) {
  const t = Date.parse(isoUtc);
  if (!Number.isFinite(t)) return "";
  const secs = Math.max(0, (nowMs - t) / 1000);
  if (secs < 90) return `${Math.round(secs)} s ago`;
  if (secs < 90 * 60) return `${Math.round(secs / 60)} min ago`;
  if (secs < 48 * 3600) return `${Math.round(secs / 3600)} h ago`;
  return `${Math.round(secs / 86400)} d ago`;
}

/**
 * The calibration in words: what the page shows as in use, and its details for the tooltip.
 * `cal` is GET /api/calibration/laser's body, or null (404: none ever attempted).
 */
export function calibrationText(cal, nowMs = Date.now()) {
  if (cal?.status === "running") return { text: "calibrating…", level: "warn", title: `calibration ${cal.id} running` };
  // The latest attempt, or the earlier one still in use after it (`current`: it failed).
  const used = cal?.in_use ? cal : cal?.current;
  if (!used || used.status !== "done") {
    return { text: "kinematic model", level: "", title: "the laser's mount as the robot's description gives it (not calibrated)" };
  }
  cal = used;
  const [, ry, rz] = cal.rotation_deg ?? [];
  const [dx] = cal.offset_m ?? [];
  const sg = cal.sigma ?? {};
  const deg = (v, sd) => `${fixed(v, 3)}° ± ${fixed(sd, 3)}`;
  const text = `ry ${deg(ry, sg.ry_deg)} · rz ${deg(rz, sg.rz_deg)} · dx ${fixed(dx * 1000, 2)} ± ${fixed(sg.dx_m * 1000, 2)} mm`
    + ` · ${ageText(cal.finished_utc, nowMs)}`;
  const residual = Number.isFinite(cal.residual_mm) ? `, residual ${fixed(cal.residual_mm, 2)} mm` : "";
  return { text, level: "ok", title: `calibration ${cal.id}: ${cal.points} points${residual}, finished ${cal.finished_utc} (rotation about the laser's y and z, offset along its x)` };
}

let loading = false;
let again = false;
let lastNote = "";

/** Read the calibration (one read at a time; one more after it when asked meanwhile). */
export async function loadCalibration() {
  if (loading) {
    again = true;
    return;
  }
  loading = true;
  try {
    do {
      again = false;
      await readCalibration();
    } while (again);
  } finally {
    loading = false;
  }
}

async function readCalibration() {
  const before = s.calibration;
  try {
    s.calibration = await get(PATH);
    s.calibrationError = "";
  } catch (err) {
    if (err instanceof ApiError && err.status === 404) {
      s.calibration = null;
      s.calibrationError = "";
    } else {
      s.calibrationError = describe(err);
    }
  }
  s.calibrationRead = true;
  const now = s.calibration;
  if (before?.status === "running" && now?.id === before.id && now.status !== "running") {
    if (now.status === "done") alertMsg("ok", `Laser calibrated: ${calibrationText(now).text}.`);
    else alertMsg("bad", `Laser calibration ${now.status}: ${now.error ?? "no reason given"}`);
  }
  render();
}

export function renderCalibration({ phase, stopped, busy, may, why, replaying, holding }) {
  const cal = s.calibration;
  const shown = !s.calibrationRead ? { text: "–", level: "", title: "" }
    : s.calibrationError ? { text: "unknown", level: "warn", title: s.calibrationError }
      : calibrationText(cal);
  const node = el("calib");
  setText(node, shown.text);
  if (node.title !== shown.title) node.title = shown.title;
  const cls = `calib ${shown.level}`;
  if (node.className !== cls) node.className = cls;
  // What the reads say, written when it changes (so a refused Calibrate's reason stays).
  const note = s.calibrationError ? `Could not read the calibration: ${s.calibrationError}`
    : cal?.status === "failed" ? `Last calibration failed: ${cal.error ?? "no reason given"}` : "";
  if (note !== lastNote) {
    lastNote = note;
    setMsg("calib-msg", note, note ? "warn" : "");
  }
  const running = cal?.status === "running" || phase === "calibrating";
  enable("calibrate", may && !busy && !stopped && !replaying && !holding && !running && !s.pending.has("calibrate"),
    why || (replaying ? NO_ROBOT : running ? "a calibration is running (Abort stops it)"
      : busy ? `the robot is ${phase}` : stopped ? "clear the stop first" : holding ? HOLDING_WHY
        : "sweep the floor here from a few arm configurations and estimate the laser's mount from them"));
}

async function startCalibration() {
  const r = await command("calibrate", "calib-msg", () => post(PATH, {}));
  if (r) {
    s.calibration = { id: r.id, status: "running" };
    render();
    loadCalibration();
  }
}

export function wireCalibration() {
  el("calibrate").addEventListener("click", startCalibration);
  window.setInterval(() => { if (s.authed) loadCalibration(); }, REFRESH_MS);
}
