// The live camera stream: each `frame` event's metadata, then its JPEG as a binary message.
// One frame decodes at a time and only the newest waits; each drawn frame is acknowledged,
// which lets the console send the next (so a busy page gets fewer frames, never old ones).

import { alertMsg } from "./alerts.js";
import { el, fixed, setText } from "./dom.js";
import { camera } from "./widgets.js";

const LATE_FRAME_MS = 500; // a frame older than this when drawn is flagged

let frameMeta = null; // the newest `frame` event, for the binary message that follows it
let decoding = false;
let waiting = null;
const shownAt = [];

/** The `frame` event: the next binary message is this frame's picture. */
export function onFrameMeta(m) {
  frameMeta = m;
}

/** A binary message: the picture of the last `frame` event, drawn and acknowledged on `ws`. */
export function onFrameBlob(blob, ws) {
  showFrame(blob, frameMeta, ws);
  frameMeta = null;
}

function showFrame(blob, meta, ws) {
  if (decoding) {
    waiting = { blob, meta, ws };
    return;
  }
  decoding = true;
  createImageBitmap(blob)
    .then((bitmap) => {
      camera.setBitmap(bitmap);
      el("camera-empty").hidden = true;
      frameStats(meta);
    })
    .catch(() => {}) // a corrupt frame: the next one replaces it
    .finally(() => {
      decoding = false;
      if (ws.readyState === WebSocket.OPEN) ws.send("ack");
      if (waiting) {
        const next = waiting;
        waiting = null;
        showFrame(next.blob, next.meta, next.ws);
      }
    });
}

function frameStats(meta) {
  const now = performance.now();
  shownAt.push(now);
  while (shownAt.length && now - shownAt[0] > 2000) shownAt.shift();
  if (shownAt.length > 1) setText(el("frame-fps"), fixed((1000 * (shownAt.length - 1)) / (now - shownAt[0]), 1));
  if (!meta) return;
  const age = Date.now() - meta.wall_s * 1000;
  setText(el("frame-seq"), String(meta.seq));
  setText(el("frame-stamp"), fixed(meta.stamp_s, 2));
  setText(el("frame-age"), fixed(age, 0));
  // A delayed picture is said so: the operator must not take an old view for the present.
  const late = age > LATE_FRAME_MS;
  if (el("frame-age").classList.contains("bad") !== late) {
    el("frame-age").classList.toggle("bad", late);
    if (late) alertMsg("warn", `The camera picture is ${(age / 1000).toFixed(1)} s old (slow link or busy machine).`);
  }
  el("camera").dataset.seq = String(meta.seq);
  document.dispatchEvent(new CustomEvent("seagrasp:frame", { detail: { seq: meta.seq, ageMs: age } }));
}

/** The camera's overlay toggles (peaks, template, cloud). */
export function wireCamera() {
  for (const [id, key] of [["ov-peaks", "peaks"], ["ov-template", "template"], ["ov-cloud", "cloud"]]) {
    el(id).addEventListener("change", (e) => { camera.overlays[key] = e.target.checked; camera.draw(); });
  }
}
