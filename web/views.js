// The two image views: the live camera (with toggled overlays) and the grasp view (the scan's
// 2D view, where the operator clicks p1 and p2, and where the plan is drawn).

import { projectAll, projector, quatToMatrix } from "./geometry.js";

/**
 * A canvas showing an image of W x H pixels, fitted into its container with the image's aspect
 * ratio (no letterbox inside the element, so a click maps straight to a pixel). Drawing uses
 * image coordinates: OpenCV's, pixel centres at integers.
 */
class ImageCanvas {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.width = Number(canvas.width) || 640;
    this.height = Number(canvas.height) || 480;
    this.cssWidth = 0;
    this.cssHeight = 0;
    this.onLayout = () => {};
    new ResizeObserver(() => this.layout()).observe(canvas.parentElement);
  }

  setImageSize(width, height) {
    if (width === this.width && height === this.height) return;
    this.width = width;
    this.height = height;
    this.layout();
  }

  layout() {
    const box = this.canvas.parentElement.getBoundingClientRect();
    if (box.width < 2 || box.height < 2) return;
    const scale = Math.min(box.width / this.width, box.height / this.height);
    this.cssWidth = Math.floor(this.width * scale);
    this.cssHeight = Math.floor(this.height * scale);
    this.canvas.style.width = `${this.cssWidth}px`;
    this.canvas.style.height = `${this.cssHeight}px`;
    const dpr = window.devicePixelRatio || 1;
    this.canvas.width = Math.max(1, Math.round(this.cssWidth * dpr));
    this.canvas.height = Math.max(1, Math.round(this.cssHeight * dpr));
    this.onLayout();
  }

  /** Canvas units per image pixel. */
  get scale() {
    return this.canvas.width / this.width;
  }

  /** Reset the context to image coordinates (pixel centres at integers). */
  imageSpace() {
    const s = this.scale;
    this.ctx.setTransform(s, 0, 0, s, 0.5 * s, 0.5 * s);
  }

  clear(color = "#05080b") {
    this.ctx.setTransform(1, 0, 0, 1, 0, 0);
    this.ctx.fillStyle = color;
    this.ctx.fillRect(0, 0, this.canvas.width, this.canvas.height);
  }

  drawImage(image) {
    this.ctx.setTransform(this.scale, 0, 0, this.scale, 0, 0);
    this.ctx.imageSmoothingEnabled = true;
    this.ctx.drawImage(image, 0, 0, this.width, this.height);
  }

  /** A pointer event's position as image coordinates [u, v]. */
  toImage(event) {
    const r = this.canvas.getBoundingClientRect();
    return [((event.clientX - r.left) / r.width) * this.width - 0.5,
      ((event.clientY - r.top) / r.height) * this.height - 0.5];
  }

  /** Lengths given in CSS pixels, as image pixels (for line widths and marker sizes). */
  px(cssPixels) {
    return (cssPixels * (window.devicePixelRatio || 1)) / this.scale;
  }
}

// Height colours: floor points faint, the object from blue (low) to red (high).
const RAMP = [[40, 90, 255], [0, 220, 255], [60, 240, 90], [255, 230, 40], [255, 70, 40]];
const FLOOR_BAND_M = 0.008; // within this of the floor a point counts as floor

/** Colour a cloud by height above its floor (the 5th percentile of z): adds `rgba`. */
export function colourByHeight(cloud) {
  const n = cloud.count;
  const rgba = new Uint8Array(4 * n);
  if (!n) return { ...cloud, rgba };
  const z = new Float32Array(n);
  for (let i = 0; i < n; i += 1) z[i] = cloud.points[3 * i + 2];
  const sorted = Float32Array.from(z).sort();
  const floor = sorted[Math.floor(0.05 * (n - 1))];
  const top = Math.max(sorted[Math.floor(0.995 * (n - 1))] - floor, 0.03);
  for (let i = 0; i < n; i += 1) {
    const h = z[i] - floor;
    const k = 4 * i;
    if (h < FLOOR_BAND_M) {
      rgba.set([70, 110, 200, 70], k);
      continue;
    }
    const f = Math.min(Math.max((h - FLOOR_BAND_M) / (top - FLOOR_BAND_M), 0), 1) * (RAMP.length - 1);
    const j = Math.min(Math.floor(f), RAMP.length - 2);
    const t = f - j;
    for (let c = 0; c < 3; c += 1) rgba[k + c] = RAMP[j][c] + t * (RAMP[j + 1][c] - RAMP[j][c]);
    rgba[k + 3] = 235;
  }
  return { ...cloud, rgba };
}

/** Paint projected cloud points (uv pairs) with their colours into an offscreen W x H layer. */
class CloudLayer {
  constructor() {
    this.canvas = document.createElement("canvas");
    this.ctx = this.canvas.getContext("2d");
    this.uv = new Float32Array(0);
  }

  render(cam, T_world_camera, cloud, width, height, fade = 1) {
    if (this.canvas.width !== width || this.canvas.height !== height) {
      this.canvas.width = width;
      this.canvas.height = height;
      this.image = this.ctx.createImageData(width, height);
    }
    const data = this.image.data;
    data.fill(0);
    if (this.uv.length < cloud.count * 2) this.uv = new Float32Array(cloud.count * 2);
    projectAll(cam, T_world_camera, cloud.points, this.uv);
    const { rgba } = cloud;
    for (let i = 0; i < cloud.count; i += 1) {
      const u = Math.round(this.uv[2 * i]);
      const v = Math.round(this.uv[2 * i + 1]);
      if (!(u >= 0 && v >= 0 && u < width && v < height)) continue;
      const k = 4 * (v * width + u);
      data[k] = rgba[4 * i];
      data[k + 1] = rgba[4 * i + 1];
      data[k + 2] = rgba[4 * i + 2];
      data[k + 3] = rgba[4 * i + 3] * fade;
    }
    this.ctx.putImageData(this.image, 0, 0);
    return this.canvas;
  }
}

function drawAxes(ctx, origin, tips, lineWidth) {
  const colors = ["#ff5a5a", "#4ee07a", "#4aa8ff"];
  tips.forEach((tip, i) => {
    if (!tip) return;
    ctx.strokeStyle = colors[i];
    ctx.lineWidth = lineWidth;
    ctx.beginPath();
    ctx.moveTo(origin[0], origin[1]);
    ctx.lineTo(tip[0], tip[1]);
    ctx.stroke();
  });
}

// --- the live camera ---------------------------------------------------------------------

export class CameraView {
  constructor(canvas) {
    this.view = new ImageCanvas(canvas);
    this.layer = new CloudLayer();
    this.bitmap = null;
    this.overlays = { peaks: true, template: true, cloud: true };
    this.cam = null;
    this.cloud = null;
    this.T_world_camera = null; // the live camera pose (from navigation), for the cloud
    this.scanFrame = null; // the newest `scan_frame` event
    this.view.onLayout = () => this.draw();
  }

  setCamera(cam) {
    this.cam = cam;
    this.view.setImageSize(cam.width, cam.height);
  }

  setBitmap(bitmap) {
    if (this.bitmap) this.bitmap.close();
    this.bitmap = bitmap;
    this.view.setImageSize(bitmap.width, bitmap.height);
    this.draw();
  }

  draw() {
    const { view } = this;
    if (!view.cssWidth) view.layout();
    if (!this.bitmap) return;
    view.drawImage(this.bitmap);
    const ctx = view.ctx;
    if (this.overlays.cloud && this.cloud && this.cam && this.T_world_camera) {
      ctx.setTransform(view.scale, 0, 0, view.scale, 0, 0);
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(this.layer.render(this.cam, this.T_world_camera, this.cloud, view.width, view.height, 0.85), 0, 0);
    }
    const f = this.scanFrame;
    if (!f) return;
    view.imageSpace();
    if (this.overlays.peaks && f.peaks.length) {
      ctx.fillStyle = "#ff3df0";
      const r = view.px(1.6);
      for (const [u, v] of f.peaks) ctx.fillRect(u - r, v - r, 2 * r, 2 * r);
    }
    if (this.overlays.template && f.template && f.template.w) {
      const { x, y, theta, w, h } = f.template;
      ctx.save();
      ctx.translate(x, y);
      ctx.rotate(theta);
      ctx.strokeStyle = f.converged ? "#ffd23f" : "#ff5a5a";
      ctx.lineWidth = view.px(2);
      ctx.setLineDash(f.converged ? [] : [view.px(6), view.px(4)]);
      ctx.strokeRect(-w / 2, -h / 2, w, h);
      ctx.setLineDash([]);
      const a = Math.min(w, h) * 0.35;
      drawAxes(ctx, [0, 0], [[a, 0], [0, a]], view.px(2));
      ctx.restore();
    }
  }
}

// --- the grasp view ----------------------------------------------------------------------

const HANDLE_CSS_PX = 12; // grab radius of a click marker

export class GraspView {
  /** `onPick(p1, p2)` is called whenever the operator places or drags a point. */
  constructor(canvas, onPick) {
    this.view = new ImageCanvas(canvas);
    this.layer = new CloudLayer();
    this.onPick = onPick;
    this.bitmap = null;
    this.cam = null;
    this.scan = null;
    this.cloud = null;
    this.plan = null;
    this.p1 = null;
    this.p2 = null;
    this.enabled = false;
    this.showCloud = true;
    this.dragging = null;
    this.view.onLayout = () => this.draw();
    canvas.addEventListener("pointerdown", (e) => this.pointerDown(e));
    canvas.addEventListener("pointermove", (e) => this.pointerMove(e));
    canvas.addEventListener("pointerup", (e) => this.pointerUp(e));
    canvas.addEventListener("pointercancel", () => { this.dragging = null; });
  }

  setCamera(cam) {
    this.cam = cam;
    this.view.setImageSize(cam.width, cam.height);
  }

  /** A (new) scan: its record and, once loaded, its 2D view image. */
  setScan(scan, bitmap) {
    if (!this.scan || !scan || this.scan.id !== scan.id) {
      this.p1 = null;
      this.p2 = null;
      this.plan = null;
      this.cloud = null;
    }
    this.scan = scan;
    if (bitmap !== undefined) {
      if (this.bitmap) this.bitmap.close();
      this.bitmap = bitmap;
    }
    this.draw();
  }

  setCloud(cloud) {
    this.cloud = cloud;
    this.draw();
  }

  setPlan(plan) {
    this.plan = plan;
    if (plan && this.scan && plan.scan_id === this.scan.id && !this.p1) {
      this.p1 = plan.p1;
      this.p2 = plan.p2;
    }
    this.draw();
  }

  setPoints(p1, p2) {
    this.p1 = p1;
    this.p2 = p2;
    this.draw();
    this.onPick(this.p1, this.p2);
  }

  setEnabled(enabled) {
    if (enabled === this.enabled) return;
    this.enabled = enabled;
    this.view.canvas.classList.toggle("pickable", enabled);
  }

  handleAt(uv) {
    const r = this.view.px(HANDLE_CSS_PX);
    for (const name of ["p2", "p1"]) {
      const p = this[name];
      if (p && Math.hypot(p[0] - uv[0], p[1] - uv[1]) <= r) return name;
    }
    return null;
  }

  clamp(uv) {
    return [Math.min(Math.max(uv[0], 0), this.view.width - 1), Math.min(Math.max(uv[1], 0), this.view.height - 1)];
  }

  pointerDown(event) {
    if (!this.enabled || event.button !== 0) return;
    const uv = this.clamp(this.view.toImage(event));
    const handle = this.handleAt(uv);
    if (handle) {
      this.dragging = handle;
      this.view.canvas.setPointerCapture(event.pointerId);
      return;
    }
    if (!this.p1 || this.p2) this.setPoints(uv, null); // first click, or start over
    else this.setPoints(this.p1, uv);
  }

  pointerMove(event) {
    if (!this.dragging) {
      if (this.enabled) this.view.canvas.style.cursor = this.handleAt(this.view.toImage(event)) ? "grab" : "crosshair";
      return;
    }
    this[this.dragging] = this.clamp(this.view.toImage(event));
    this.draw();
  }

  pointerUp() {
    if (!this.dragging) return;
    this.dragging = null;
    this.onPick(this.p1, this.p2);
  }

  draw() {
    const { view } = this;
    if (!view.cssWidth) view.layout();
    view.clear();
    const ctx = view.ctx;
    if (!this.bitmap) return;
    view.drawImage(this.bitmap);
    const T = this.scan?.T_world_camera;
    if (this.showCloud && this.cloud && this.cam && T) {
      ctx.setTransform(view.scale, 0, 0, view.scale, 0, 0);
      ctx.imageSmoothingEnabled = false;
      ctx.drawImage(this.layer.render(this.cam, T, this.cloud, view.width, view.height), 0, 0);
    }
    view.imageSpace();
    if (this.plan && this.cam && T && this.plan.scan_id === this.scan.id) this.drawPlan(T);
    this.drawClicks();
  }

  drawPlan(T) {
    const { view, plan } = this;
    const ctx = view.ctx;
    const project = projector(this.cam, T);
    ctx.fillStyle = "#ffffff";
    const r = view.px(1.5);
    for (const p of plan.cropped_points) {
      const uv = project(p);
      if (uv) ctx.fillRect(uv[0] - r, uv[1] - r, 2 * r, 2 * r);
    }
    const g = plan.grasp.position;
    const R = quatToMatrix(plan.grasp.quaternion_wxyz);
    const origin = project(g);
    if (!origin) return;
    const L = 0.05; // axes of G, 5 cm
    const tips = [0, 1, 2].map((k) => project([g[0] + L * R[0][k], g[1] + L * R[1][k], g[2] + L * R[2][k]]));
    ctx.lineCap = "round";
    drawAxes(ctx, origin, tips, view.px(3));
    ctx.fillStyle = "#ffffff";
    ctx.beginPath();
    ctx.arc(origin[0], origin[1], view.px(4), 0, 2 * Math.PI);
    ctx.fill();
    ctx.font = `${view.px(13)}px system-ui, sans-serif`;
    ctx.fillText("G", origin[0] + view.px(7), origin[1] - view.px(7));
  }

  drawClicks() {
    const { view, p1, p2 } = this;
    const ctx = view.ctx;
    if (p1 && p2) {
      ctx.strokeStyle = "#3fc1c9";
      ctx.lineWidth = view.px(2);
      ctx.setLineDash([view.px(6), view.px(4)]);
      ctx.beginPath();
      ctx.moveTo(p1[0], p1[1]);
      ctx.lineTo(p2[0], p2[1]);
      ctx.stroke();
      ctx.setLineDash([]);
    }
    ctx.font = `bold ${view.px(12)}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    [p1, p2].forEach((p, i) => {
      if (!p) return;
      // A ring around the point (which stays visible) and its number beside it.
      ctx.strokeStyle = "rgba(5, 8, 11, 0.8)";
      ctx.lineWidth = view.px(4);
      ctx.beginPath();
      ctx.arc(p[0], p[1], view.px(7), 0, 2 * Math.PI);
      ctx.stroke();
      ctx.strokeStyle = "#3fc1c9";
      ctx.lineWidth = view.px(2);
      ctx.stroke();
      const lx = p[0] + view.px(13);
      const ly = p[1] - view.px(13);
      ctx.fillStyle = "#3fc1c9";
      ctx.beginPath();
      ctx.arc(lx, ly, view.px(8), 0, 2 * Math.PI);
      ctx.fill();
      ctx.fillStyle = "#05080b";
      ctx.fillText(String(i + 1), lx, ly + view.px(0.5));
    });
    ctx.textAlign = "start";
    ctx.textBaseline = "alphabetic";
  }
}
