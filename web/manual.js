// The manual commands: open or close the jaw, stow the arm, jog one joint by a step.

import { post } from "./api.js";
import { command } from "./commands.js";
import { el, enable } from "./dom.js";
import { NO_ROBOT, s } from "./state.js";

const BUTTONS = ["jaw-open", "jaw-close", "stow", "jog-minus", "jog-plus"];

export function renderManual({ phase, stopped, busy, may, why, replaying }) {
  const manualOk = may && !busy && !stopped && !replaying;
  for (const id of BUTTONS) {
    enable(id, manualOk && !s.pending.has(id),
      why || (replaying ? NO_ROBOT : busy ? `the robot is ${phase}` : stopped ? "clear the stop first" : ""));
  }
}

function manual(name, path, body) {
  return command(name, "manual-msg", () => post(path, body));
}

function jog(sign) {
  const step = Math.min(Math.abs(Number(el("jog-step").value) || 0.05), s.ui?.max_jog_rad ?? 0.2);
  manual(sign > 0 ? "jog-plus" : "jog-minus", "/api/arm/jog", { joint: el("jog-joint").value, delta_rad: sign * step });
}

/** The joints to jog and the largest step, from GET /api/ui. */
export function setUpManual(ui) {
  el("jog-step").max = String(ui.max_jog_rad);
  el("jog-joint").replaceChildren(...ui.joints.map((name) => new Option(name, name)));
}

export function wireManual() {
  el("jaw-open").addEventListener("click", () => manual("jaw-open", "/api/jaw", { open: true }));
  el("jaw-close").addEventListener("click", () => manual("jaw-close", "/api/jaw", { open: false }));
  el("stow").addEventListener("click", () => manual("stow", "/api/arm/stow"));
  el("jog-minus").addEventListener("click", () => jog(-1));
  el("jog-plus").addEventListener("click", () => jog(1));
  // A tall console has room for the manual commands; a small one keeps them folded away.
  if (window.innerHeight >= 900) el("manual").open = true;
}
