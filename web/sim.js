// What depends on where the robot's data comes from: the sim's scene (choose, reseed, reset)
// and a replay's banner (what plays, how far, and once it has ended, what can be done).

import { post } from "./api.js";
import { alertMsg } from "./alerts.js";
import { command } from "./commands.js";
import { el, enable, fixed, setMsg, setText, show } from "./dom.js";
import { forgetScan } from "./scan_panel.js";
import { render, s } from "./state.js";
import { camera } from "./widgets.js";

export function renderSim({ phase, stopped, busy, may, why }) {
  renderReplay();
  show("sim-scene", s.telemetry?.driver.kind === "sim" && Boolean(s.ui?.sim));
  enable("reset-scene", may && !busy && !stopped && !s.pending.has("reset-scene"),
    why || (busy ? `the robot is ${phase}: abort it first` : stopped ? "clear the stop first"
      : "rebuild the scene: the robot starts over and the console is idle again"));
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

let replayEndSeen = false;

/** The replay has played to its end (seen in telemetry or as an event): said once. */
export function onReplayEnded() {
  if (replayEndSeen) return;
  replayEndSeen = true;
  alertMsg("warn", "The replay has ended: its scan stays browsable; restart with --driver replay to play it again.");
  render();
}

/** The `replay_ended` event. */
export function onReplayEndedEvent(m) {
  if (s.telemetry?.replay) Object.assign(s.telemetry.replay, { ended: true, position_s: m.position_s });
  onReplayEnded();
}

/** The `sim_reset` event: the scene was rebuilt (from any page or script). */
export function onSimReset(e) {
  forgetScan();
  s.phase = e.phase;
  el("scene").value = e.scene;
  el("seed").value = String(e.seed);
  alertMsg("ok", `Scene reset: ${e.scene}, seed ${e.seed}; the robot starts over.`);
  render();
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

/** The sim's scenes and the current one, from GET /api/ui (absent on other drivers). */
export function setUpSim(ui) {
  if (!ui.sim) return;
  el("scene").replaceChildren(...ui.sim.scenes.map((name) => new Option(name, name)));
  el("scene").value = ui.sim.scene;
  el("seed").value = String(ui.sim.seed);
}

export function wireSim() {
  el("reset-scene").addEventListener("click", resetScene);
}
