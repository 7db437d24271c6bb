// The `telemetry` event (and GET /api/state, of the same shape): the vehicle, joints, driver
// and data disk in the telemetry panel, the phase and the lease, and what a new phase starts.

import { alertMsg } from "./alerts.js";
import { loadCalibration } from "./calibration.js";
import { el, fixed, setText } from "./dom.js";
import { closeApproval } from "./execute_panel.js";
import { multiply, vehicleTransform } from "./geometry.js";
import { loadLatestGrasp, refreshGrasp } from "./grasps.js";
import { onReplayEnded } from "./sim.js";
import { render, s } from "./state.js";
import { camera, chart } from "./widgets.js";

export function onTelemetry(t) {
  s.lastTelemetryMs = performance.now();
  const replayEnds = t.replay?.ended && s.telemetry?.replay?.ended === false;
  s.telemetry = t;
  if (replayEnds) onReplayEnded();
  const phaseChanged = t.phase !== s.phase;
  s.phase = t.phase;
  s.holder = t.control?.holder ?? null;
  s.holderName = t.control?.holder_name ?? null;
  setText(el("veh-x"), fixed(t.vehicle.x, 3));
  setText(el("veh-y"), fixed(t.vehicle.y, 3));
  setText(el("veh-z"), fixed(t.vehicle.z, 3));
  setText(el("veh-yaw"), fixed((t.vehicle.yaw * 180) / Math.PI, 1));
  setText(el("veh-roll"), fixed(((t.vehicle.roll ?? 0) * 180) / Math.PI, 2));
  setText(el("veh-pitch"), fixed(((t.vehicle.pitch ?? 0) * 180) / Math.PI, 2));
  setText(el("rtf"), fixed(t.real_time_factor, 2));
  const link = t.link ? (t.link.alive ? " · link ok" : " · LINK LOST") : "";
  setText(el("driver"), `${t.driver.kind} · ${t.driver.connected ? "connected" : "disconnected"}${link}`);
  el("driver").classList.toggle("bad", !t.driver.connected || (t.link && !t.link.alive));
  renderJoints(t.joints);
  renderDisk(t.disk);
  chart.addNav(t.robot_time_s, t.vehicle);
  // The live camera pose for the cloud overlay: the vehicle's pose and the camera's mount.
  if (s.ui) camera.T_world_camera = multiply(vehicleTransform(t.vehicle), s.ui.T_vehicle_camera);
  if (phaseChanged) onPhase(t.phase);
  render();
}

function onPhase(phase) {
  // A calibration starts or ends with the phase `calibrating` (from any page or script).
  if (s.authed) loadCalibration();
  // A plan made by another console shows here too.
  if (phase === "planned" && (!s.grasp || s.grasp.status !== "planned")) loadLatestGrasp();
  if (phase === "stopped") {
    closeApproval();
    alertMsg("bad", "Robot stopped (e-stop): motion halted, the jaw keeps its grip.");
  }
  if (s.grasp && ["succeeded", "failed", "aborted", "stopped", "idle"].includes(phase)) refreshGrasp(s.grasp.id);
}

/** The joints table's unit column: rad, with m for the prismatic joints if the robot has any. */
export function setUpJoints(robot) {
  const prismatic = robot.joints.some((j) => j.type === "prismatic");
  setText(el("joints-unit"), prismatic ? "rad | m" : "rad");
}

const isPrismatic = (name) => s.robot?.joints.find((j) => j.name === name)?.type === "prismatic";

function renderJoints(joints) {
  const body = el("joints");
  for (const [name, value] of Object.entries(joints)) {
    let row = body.querySelector(`tr[data-joint="${name}"]`);
    if (!row) {
      row = document.createElement("tr");
      row.dataset.joint = name;
      row.innerHTML = "<th scope=\"row\"></th><td></td><td></td>";
      row.cells[0].textContent = name;
      body.append(row);
    }
    // A prismatic joint's value is a length [m]: no degrees.
    const linear = isPrismatic(name);
    setText(row.cells[1], linear ? `${fixed(value, 3)} m` : fixed(value, 3));
    setText(row.cells[2], linear ? "–" : fixed((value * 180) / Math.PI, 1));
  }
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
