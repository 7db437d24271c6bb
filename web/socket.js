// The connection to the console: GET /api/state first (a refused token is said so), then the
// websocket, its JSON events dispatched through one table of handlers by their `type`, its
// binary messages (camera frames) to one handler; reconnects with back-off, and the link pill.

import { ApiError, get, socketUrl } from "./api.js";
import { el, setText } from "./dom.js";
import { render, s } from "./state.js";

const RETRY_MS = [500, 1000, 2000, 4000];
const STALE_MS = 1500; // telemetry older than this marks the link as stalled

let attempt = 0;
let hooks = null;

export function setLink(state, text) {
  const link = el("link");
  const cls = `pill pill-${state}`;
  if (link.className !== cls) link.className = cls;
  setText(link, text);
}

/** The link pill of a working stream: live from a robot, or a replay of a recording. */
function liveLink() {
  const r = s.telemetry?.replay;
  if (!r) return ["ok", "live"];
  return r.ended ? ["warn", "replay ended"] : ["ok", "replay"];
}

/**
 * Connect, and stay connected.
 * @param {object} h
 * @param {() => Promise<void>} h.setUp once, after the token is accepted: read what the page needs
 * @param {(state: object) => void} h.onState GET /api/state's answer (the telemetry's shape)
 * @param {Object<string, (m: object) => void>} h.handlers the websocket's events, by `type`
 * @param {(blob: Blob, ws: WebSocket) => void} h.onBinary a binary message (a camera frame)
 */
export function connect(h) {
  hooks = h;
  start();
  // While the socket is open, say whether telemetry still flows.
  window.setInterval(() => {
    if (!s.socketOpen) return;
    if (performance.now() - s.lastTelemetryMs > STALE_MS) setLink("warn", "stalled");
    else if (s.telemetry && !s.telemetry.driver.connected) setLink("bad", "robot disconnected");
    else if (s.telemetry?.link && !s.telemetry.link.alive) setLink("bad", "robot link lost");
    else setLink(...liveLink());
  }, 250);
}

let setUpDone = false;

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
  if (!setUpDone) {
    await hooks.setUp();
    setUpDone = true;
  }
  hooks.onState(state);
  openSocket();
}

function openSocket() {
  const ws = new WebSocket(socketUrl());
  ws.binaryType = "blob";
  ws.onopen = () => {
    attempt = 0;
    s.socketOpen = true;
    setLink(...liveLink());
  };
  ws.onmessage = (event) => {
    if (typeof event.data !== "string") {
      hooks.onBinary(event.data, ws);
      return;
    }
    const m = JSON.parse(event.data);
    // An event this page does not know (a newer console) is ignored.
    if (Object.hasOwn(hooks.handlers, m.type)) hooks.handlers[m.type](m);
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
