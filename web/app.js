// The console page: live camera and telemetry over the websocket, authenticated by the
// ?token= of the page's own URL (sent as a Bearer header to the REST API).

const token = new URLSearchParams(window.location.search).get("token") ?? "";
const RETRY_MS = [500, 1000, 2000, 4000];
const STALE_MS = 1500; // telemetry older than this marks the link as stalled

const el = (id) => document.getElementById(id);
const canvas = el("camera");
const ctx = canvas.getContext("2d");

function fixed(value, digits) {
  return Number.isFinite(value) ? value.toFixed(digits) : "–";
}

function setLink(state, text) {
  const link = el("link");
  link.className = `pill pill-${state}`;
  link.textContent = text;
}

// --- telemetry ---------------------------------------------------------------------------

let lastTelemetryMs = 0;

function renderState(s) {
  lastTelemetryMs = performance.now();
  el("phase").textContent = s.phase;
  el("veh-x").textContent = fixed(s.vehicle.x, 3);
  el("veh-y").textContent = fixed(s.vehicle.y, 3);
  el("veh-z").textContent = fixed(s.vehicle.z, 3);
  el("veh-yaw").textContent = fixed((s.vehicle.yaw * 180) / Math.PI, 1);
  el("robot-time").textContent = fixed(s.robot_time_s, 2);
  el("rtf").textContent = fixed(s.real_time_factor, 2);
  el("driver").textContent = `${s.driver.kind} · ${s.driver.connected ? "connected" : "disconnected"}`;
  el("driver").classList.toggle("bad", !s.driver.connected);
  renderJoints(s.joints);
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
    row.cells[1].textContent = fixed(rad, 3);
    row.cells[2].textContent = fixed((rad * 180) / Math.PI, 1);
  }
}

// --- camera ------------------------------------------------------------------------------

// Decode one frame at a time; while one decodes, only the newest arrival waits (keep latest).
let decoding = false;
let waiting = null;
const shownAt = [];

function showFrame(blob, meta) {
  if (decoding) {
    waiting = { blob, meta };
    return;
  }
  decoding = true;
  createImageBitmap(blob)
    .then((bitmap) => {
      if (canvas.width !== bitmap.width || canvas.height !== bitmap.height) {
        canvas.width = bitmap.width;
        canvas.height = bitmap.height;
      }
      ctx.drawImage(bitmap, 0, 0);
      bitmap.close();
      el("camera-empty").hidden = true;
      frameStats(meta);
    })
    .catch(() => {}) // a corrupt frame: the next one replaces it
    .finally(() => {
      decoding = false;
      if (waiting) {
        const next = waiting;
        waiting = null;
        showFrame(next.blob, next.meta);
      }
    });
}

function frameStats(meta) {
  const now = performance.now();
  shownAt.push(now);
  while (shownAt.length && now - shownAt[0] > 2000) shownAt.shift();
  if (shownAt.length > 1) {
    el("frame-fps").textContent = fixed((1000 * (shownAt.length - 1)) / (now - shownAt[0]), 1);
  }
  if (!meta) return;
  el("frame-seq").textContent = String(meta.seq);
  el("frame-stamp").textContent = fixed(meta.stamp_s, 2);
  el("frame-latency").textContent = fixed(Date.now() - meta.wall_s * 1000, 0);
}

// --- link --------------------------------------------------------------------------------

let attempt = 0;
let socketOpen = false;

async function tokenAccepted() {
  const response = await fetch("/api/state", { headers: { Authorization: `Bearer ${token}` } });
  if (response.status === 401) return false;
  if (response.ok) renderState(await response.json());
  return true;
}

async function start() {
  let accepted;
  try {
    accepted = await tokenAccepted();
  } catch {
    retry();
    return;
  }
  if (!accepted) {
    el("auth-error").hidden = false;
    el("camera-empty").textContent = "no camera without a valid token";
    setLink("bad", "token refused");
    return;
  }
  el("auth-error").hidden = true;
  openSocket();
}

function retry() {
  setLink("wait", "reconnecting");
  const delay = RETRY_MS[Math.min(attempt, RETRY_MS.length - 1)];
  attempt += 1;
  window.setTimeout(start, delay);
}

function openSocket() {
  const scheme = window.location.protocol === "https:" ? "wss" : "ws";
  const ws = new WebSocket(`${scheme}://${window.location.host}/ws?token=${encodeURIComponent(token)}`);
  ws.binaryType = "blob";
  let frameMeta = null;

  ws.onopen = () => {
    attempt = 0;
    socketOpen = true;
    setLink("ok", "live");
  };
  ws.onmessage = (event) => {
    if (typeof event.data !== "string") {
      showFrame(event.data, frameMeta);
      frameMeta = null;
      return;
    }
    const message = JSON.parse(event.data);
    if (message.type === "frame") frameMeta = message;
    else if (message.type === "telemetry") renderState(message);
  };
  // A refused token also lands here; start() re-checks it over REST and says so.
  ws.onclose = () => {
    socketOpen = false;
    retry();
  };
}

// While the socket is open, say whether telemetry still flows.
window.setInterval(() => {
  if (!socketOpen) return;
  if (performance.now() - lastTelemetryMs > STALE_MS) setLink("warn", "stalled");
  else setLink("ok", "live");
}, 500);

start();
