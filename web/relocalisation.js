// The visual-vs-navigation offset while a scan is held (from the scan's end through the
// execution): `relocalisation` of the telemetry, `{ok, dx_m, dy_m, dz_m, dyaw_rad, age_s}`
// (visual minus navigation, world frame), null when no scan is held (hidden then). When the
// camera loses the scan's floor the execution holds, and the page says so plainly.

import { alertMsg } from "./alerts.js";
import { el, setText, show } from "./dom.js";
import { s } from "./state.js";

const signed = (v, digits) => (Number.isFinite(v) ? `${v >= 0 ? "+" : ""}${v.toFixed(digits)}` : "–");

/** The offset in words: x, y, z [mm], yaw [deg] and the last good visual fix's age [s]. */
export function offsetText(r) {
  const mm = (m) => signed(m * 1000, 0);
  const yawDeg = signed((r.dyaw_rad * 180) / Math.PI, 2);
  return `x ${mm(r.dx_m)} · y ${mm(r.dy_m)} · z ${mm(r.dz_m)} mm · yaw ${yawDeg}°`;
}

export function renderRelocalisation() {
  const r = s.telemetry?.relocalisation ?? null;
  show("reloc", Boolean(r));
  const lost = Boolean(r && !r.ok);
  if (r) {
    const age = Number.isFinite(r.age_s) ? `${r.age_s.toFixed(1)} s ago` : "never";
    setText(el("reloc-head"), lost ? "visual estimate lost" : "visual − navigation");
    setText(el("reloc-text"), lost ? `last good fix ${age}; its offset was ${offsetText(r)}`
      : `${offsetText(r)} · fix ${age}`);
    el("reloc").classList.toggle("bad", lost);
  }
  if (lost && !s.relocLost) {
    alertMsg("bad", "Visual estimate lost: the camera no longer sees the scan's floor; an execution holds rather than trust the navigation.");
  }
  s.relocLost = lost;
}
