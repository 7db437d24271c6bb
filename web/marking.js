// The object box: the operator drags a box around the object on the live camera view (mouse
// or touch; Esc or Clear removes it), and the next scan start sends it as `roi_object`, with
// `coverage: "auto"` when asked for. The live stream is the camera's raw image, and every
// pixel of the API is a pinhole pixel of K: the box goes back through the lens
// (`/api/camera` distortion) before it is sent.

import { el, setMsg, setText, show } from "./dom.js";
import { hasLens, undistortPixel } from "./geometry.js";
import { s } from "./state.js";
import { camera } from "./widgets.js";

export const MIN_BOX_PX = 16; // the console's least roi_object side [px]
const EDGE_STEPS = 32; // samples per side of the box taken through the lens
const BOX_COLOUR = "#7cf5a0";

/**
 * The pinhole box [x, y, w, h] (ints, px of K) that bounds the raw image's box `raw`
 * ({u0, v0, u1, v1}: drag corners in raw pixels, u0 <= u1, v0 <= v1, as cv2.selectROI:
 * w = u1 - u0), clipped to the W x H image. Through a lens the box's edges bend: each side is
 * sampled, taken to pinhole pixels, and bounded.
 */
export function pinholeBox(cam, raw, width, height) {
  if (!hasLens(cam)) return clip([raw.u0, raw.v0, raw.u1, raw.v1], width, height);
  // The box's outline in pixel-centre coordinates (pixel u spans u - 0.5 .. u + 0.5).
  const [a, b, c, d] = [raw.u0 - 0.5, raw.v0 - 0.5, raw.u1 - 0.5, raw.v1 - 0.5];
  let [uMin, vMin, uMax, vMax] = [Infinity, Infinity, -Infinity, -Infinity];
  for (let k = 0; k <= EDGE_STEPS; k += 1) {
    const t = k / EDGE_STEPS;
    const u = a + t * (c - a);
    const v = b + t * (d - b);
    for (const p of [[u, b], [u, d], [a, v], [c, v]]) {
      const [x, y] = undistortPixel(cam, p);
      uMin = Math.min(uMin, x);
      vMin = Math.min(vMin, y);
      uMax = Math.max(uMax, x);
      vMax = Math.max(vMax, y);
    }
  }
  return clip([Math.floor(uMin + 0.5), Math.floor(vMin + 0.5), Math.ceil(uMax + 0.5), Math.ceil(vMax + 0.5)],
    width, height);
}

function clip([x0, y0, x1, y1], width, height) {
  const cx0 = Math.min(Math.max(x0, 0), width);
  const cy0 = Math.min(Math.max(y0, 0), height);
  const cx1 = Math.min(Math.max(x1, 0), width);
  const cy1 = Math.min(Math.max(y1, 0), height);
  return [cx0, cy0, cx1 - cx0, cy1 - cy0];
}

/** The box the operator drags on an image view, drawn as one of the view's layers. */
export class ObjectMarker {
  /** `view`: the live view's ImageCanvas; `onChange()` after the box was set or cleared. */
  constructor(view, onChange) {
    this.view = view;
    this.onChange = onChange;
    this.raw = null; // {u0, v0, u1, v1}: raw image pixels
    this.start = null; // the drag's first corner while dragging
    this.previous = null; // the box before this drag (kept when the drag is no box)
    this.enabled = false;
    const canvas = view.canvas;
    canvas.addEventListener("pointerdown", (e) => this.pointerDown(e));
    canvas.addEventListener("pointermove", (e) => this.pointerMove(e));
    canvas.addEventListener("pointerup", (e) => this.pointerUp(e));
    canvas.addEventListener("pointercancel", () => this.cancelDrag());
  }

  setEnabled(enabled) {
    if (enabled === this.enabled) return;
    this.enabled = enabled;
    this.view.canvas.classList.toggle("markable", enabled);
    this.view.canvas.title = enabled ? "Drag a box around the object: the next scan sweeps over it (Esc clears it)" : "";
    if (!enabled) this.cancelDrag();
  }

  /** A pointer's position as a whole raw pixel, in the image (the drag's corner). */
  corner(event) {
    const [u, v] = this.view.toImage(event);
    return [Math.min(Math.max(Math.round(u), 0), this.view.width), Math.min(Math.max(Math.round(v), 0), this.view.height)];
  }

  pointerDown(event) {
    if (!this.enabled || (event.pointerType === "mouse" && event.button !== 0)) return;
    event.preventDefault();
    this.start = this.corner(event);
    this.previous = this.raw;
    this.view.canvas.setPointerCapture(event.pointerId);
  }

  pointerMove(event) {
    if (!this.start) return;
    this.raw = ordered(this.start, this.corner(event));
    this.redraw();
  }

  pointerUp(event) {
    if (!this.start) return;
    this.raw = ordered(this.start, this.corner(event));
    this.start = null;
    const box = this.box();
    // A click or a tiny drag is no box: the one before stays.
    if (!box || box[2] < MIN_BOX_PX || box[3] < MIN_BOX_PX) {
      this.raw = this.previous;
      setMsg("mark-msg", `A box needs ${MIN_BOX_PX} × ${MIN_BOX_PX} px at least: drag around the object.`, "warn");
    } else {
      setMsg("mark-msg", "");
    }
    this.redraw();
    this.onChange();
  }

  cancelDrag() {
    if (!this.start) return;
    this.start = null;
    this.raw = this.previous;
    this.redraw();
  }

  clear() {
    this.start = null;
    this.raw = null;
    setMsg("mark-msg", "");
    this.redraw();
    this.onChange();
  }

  redraw() {
    camera.draw();
  }

  /** The box as `roi_object` (pinhole pixels of K), or null when none is marked. */
  box() {
    if (!this.raw || !s.cam) return null;
    return pinholeBox(s.cam, this.raw, this.view.width, this.view.height);
  }

  /** Over the live image: the box where the raw image shows it. */
  draw(view) {
    const r = this.raw;
    if (!r) return;
    const ctx = view.ctx;
    // Pixel u spans u .. u + 1 in this transform: the box's edges are its corners.
    ctx.setTransform(view.scale, 0, 0, view.scale, 0, 0);
    const [w, h] = [r.u1 - r.u0, r.v1 - r.v0];
    ctx.strokeStyle = "rgba(5, 8, 11, 0.8)";
    ctx.lineWidth = view.px(4);
    ctx.strokeRect(r.u0, r.v0, w, h);
    ctx.strokeStyle = BOX_COLOUR;
    ctx.lineWidth = view.px(2);
    ctx.setLineDash(this.start ? [view.px(6), view.px(4)] : []);
    ctx.strokeRect(r.u0, r.v0, w, h);
    ctx.setLineDash([]);
    if (!this.start) {
      ctx.font = `bold ${view.px(11)}px system-ui, sans-serif`;
      ctx.fillStyle = BOX_COLOUR;
      ctx.textBaseline = "bottom";
      ctx.fillText("object", r.u0 + view.px(2), Math.max(r.v0 - view.px(3), view.px(12)));
      ctx.textBaseline = "alphabetic";
    }
  }
}

function ordered([a, b], [c, d]) {
  return { u0: Math.min(a, c), v0: Math.min(b, d), u1: Math.max(a, c), v1: Math.max(b, d) };
}

export const marker = new ObjectMarker(camera.view, () => renderMarking());

/** The box's text, the Clear button and whether the live view takes a drag. */
export function renderMarking(ctx) {
  if (ctx) marker.setEnabled(Boolean(ctx.may && !ctx.replaying));
  const box = marker.box();
  setText(el("mark-box"), box ? `${box[0]}, ${box[1]} · ${box[2]} × ${box[3]} px` : "none");
  el("mark-box").dataset.box = box ? box.join(",") : "";
  show("clear-box", Boolean(marker.raw));
}

/** What the next `POST /api/scans` adds to its body: the marked box and the coverage asked for. */
export function scanRequest() {
  const body = {};
  const box = marker.box();
  if (box && box[2] >= MIN_BOX_PX && box[3] >= MIN_BOX_PX) body.roi_object = box;
  if (el("coverage-auto").checked) body.coverage = "auto";
  return body;
}

/** The scan started with the box: it is spent (the scan's coverage shows it from now on). */
export function onScanStarted() {
  if (marker.raw) marker.clear();
}

export function wireMarking() {
  camera.layers.push(marker);
  el("clear-box").addEventListener("click", () => marker.clear());
  window.addEventListener("keydown", (e) => {
    if (e.key !== "Escape" || document.querySelector("dialog[open]")) return;
    if (marker.start) marker.cancelDrag();
    else if (marker.raw) marker.clear();
  });
}
