// The scan's sweeps in the scan panel: what was planned (the 202 reply's `planned_sweeps`, then
// the status's, which grows as auto coverage chooses more) and what each sweep gave (the
// status's `sweeps`: frames, points, floor residual, the reason for it), and where the scan is
// over all of them. A console that sends neither shows the one sweep's counters only.

import { el, setText, show } from "./dom.js";
import { s } from "./state.js";

const started = { id: null, planned: [] }; // the 202 reply of this page's last scan start

/** The 202 reply of `POST /api/scans` (its `planned_sweeps` may be missing). */
export function onScanCreated(reply) {
  started.id = reply.id;
  started.planned = Array.isArray(reply.planned_sweeps) ? reply.planned_sweeps : [];
}

const num = (x, digits) => (Number.isFinite(x) ? x.toFixed(digits) : "–");

/** The sweep joint's unit (rad or m), from GET /api/robot. */
function jointUnit() {
  const joint = s.robot?.joints?.find((j) => j.name === s.robot.sweep_joint);
  return joint?.type === "prismatic" ? "m" : "rad";
}

function offsetWords(o) {
  if (!o || (!o.x && !o.y && !o.yaw)) return "from the start";
  return `moved ${num(100 * o.x, 0)}, ${num(100 * o.y, 0)} cm · yaw ${num((o.yaw * 180) / Math.PI, 0)}°`;
}

function cell(row, text, cls = "") {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  row.append(td);
  return td;
}

export function renderSweeps() {
  const scan = s.scan;
  const planned = Array.isArray(scan?.planned_sweeps) && scan.planned_sweeps.length ? scan.planned_sweeps
    : scan && started.id === scan.id ? started.planned : [];
  const runs = Array.isArray(scan?.sweeps) ? scan.sweeps : [];
  const n = Math.max(planned.length, runs.length);
  show("sweeps-box", n > 0);
  if (!n) return;
  const unit = jointUnit();
  const auto = scan.coverage === "auto";
  setText(el("scan-sweeps"), `${Math.max(runs.length, 1)} / ${n}${auto ? " · auto" : ""}`);
  // One sweep: its plan on the line; several: how far the scan is over all of them.
  const one = n === 1 && planned[0];
  setText(el("sweeps-summary"), one ? `${num(one.sweep_from, 2)} → ${num(one.sweep_to, 2)} ${unit} · ${num(one.speed, 2)} ${unit}/s`
    : `${Math.round(100 * (scan.progress ?? 0))} % of all`);
  const body = el("sweeps-body");
  const key = JSON.stringify([scan.id, planned, runs]);
  if (body.dataset.key === key) return;
  body.dataset.key = key;
  body.innerHTML = "";
  setText(el("sweeps-unit"), unit);
  setText(el("sweeps-speed-unit"), `${unit}/s`);
  for (let i = 0; i < n; i += 1) {
    const p = planned[i];
    const r = runs[i];
    const row = document.createElement("tr");
    row.dataset.sweep = String(i + 1);
    cell(row, String(i + 1), "idx");
    cell(row, p ? `${num(p.sweep_from, 2)} → ${num(p.sweep_to, 2)}` : "–");
    cell(row, p ? num(p.speed, 2) : "–");
    cell(row, r ? String(r.frames) : "–");
    cell(row, r ? String(r.points) : "–");
    cell(row, r && Number.isFinite(r.residual_mm) ? `${num(r.residual_mm, 1)} mm` : "–");
    row.title = offsetWords(r?.vehicle_offset ?? p?.vehicle_offset);
    body.append(row);
    const why = [p?.reason, r?.reason && r.reason !== p?.reason ? r.reason : null].filter(Boolean);
    if (why.length) {
      const note = document.createElement("tr");
      note.className = "why";
      const td = cell(note, why.join(" · "));
      td.colSpan = 6;
      body.append(note);
    }
  }
}
