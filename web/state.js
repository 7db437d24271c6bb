// The page's state: what the console last said and what this page has in flight. One object,
// written by the event handlers and the commands, read by the panels when they render.

import { clientId } from "./api.js";

const BUSY = new Set(["scanning", "executing", "calibrating"]);
export const HOLDING_WHY = "the jaw holds an object: put it down first (Place back or Release here) or open the jaw";
export const NO_ROBOT = "replaying a recording: there is no robot to command";

export const s = {
  authed: false,
  socketOpen: false,
  lastTelemetryMs: 0,
  telemetry: null,
  phase: null,
  holder: null,
  holderName: null, // the person who holds control (GET /api/state control.holder_name)
  me: null, // GET /api/me: {name, role} of this page's token
  ui: null,
  robot: null, // GET /api/robot: the robot's joints (name, type, role, limits), sweep and jaw joints
  cam: null,
  scan: null, // the newest scan (GET /api/scans/{id})
  viewFor: null, // scan id whose 2D view is loaded
  cloudFor: null,
  cloudAt: 0,
  cloudLoading: false,
  grasp: null, // the newest plan on the newest scan
  planError: "",
  suggestions: null, // {scanId, list, reason, error}: POST /api/scans/{id}/suggestions of a scan
  pending: new Set(), // commands in flight
  lostFrames: 0,
  diskLow: false, // the data disk was below its free-space floor at the last telemetry
  calibration: null, // GET /api/calibration/laser (null: 404, none attempted yet)
  calibrationRead: false, // it has been read once (else the page does not know yet)
  calibrationError: "", // why it could not be read (not a 404)
  relocLost: false, // the telemetry's relocalisation said the visual estimate is lost
};

export const mine = () => s.holder === clientId;
// A viewer watches and presses Stop; commands need an operator's token.
export const isViewer = () => s.me?.role === "viewer";
export const VIEWER_WHY = "you are a viewer: you can watch and press Stop; commands need an operator's token";
export const mayCommand = () => s.authed && !isViewer() && (s.holder === null || mine());

/**
 * What every panel's rendering depends on, worked out once per frame: the phase and what it
 * allows, whether this page may command (and why not), and whether the newest scan is usable.
 */
function context() {
  const phase = s.phase ?? "–";
  const may = mayCommand();
  const scan = s.scan;
  return {
    phase,
    stopped: phase === "stopped",
    busy: BUSY.has(phase),
    may,
    why: !s.authed ? "no valid token" : isViewer() ? VIEWER_WHY : !may ? "another console has control" : "",
    // A replay has no robot to command: the console refuses scans, approvals and manual moves.
    replaying: Boolean(s.telemetry?.replay),
    // What the jaw holds hides the floor the scan tracks: it is put down first.
    holding: Boolean(s.telemetry?.holding),
    scanUsable: Boolean(scan && scan.status !== "running" && scan.points > 0 && scan.T_world_camera
      && s.viewFor === scan.id),
  };
}

const renderers = [];

/** Add a panel's `render(ctx)`; they run in the order they were added. */
export function onRender(fn) {
  renderers.push(fn);
}

let renderQueued = false;

/** Render every panel at the next animation frame (many calls in one frame render once). */
export function render() {
  if (renderQueued) return;
  renderQueued = true;
  window.requestAnimationFrame(() => {
    renderQueued = false;
    const ctx = context();
    for (const fn of renderers) fn(ctx);
  });
}
