// The grasp view: the scan's 2D view, where the operator clicks (and drags) p1 and p2, with
// the scan's cloud reprojected, the console's suggested grasps as numbered pairs, and the plan
// (its cropped points, the grasp frame G) drawn.

import { projector, quatToMatrix } from "./geometry.js";
import { CloudLayer, ImageCanvas, drawAxes } from "./image_canvas.js";

const HANDLE_CSS_PX = 12; // grab radius of a click marker
const SUGGESTION_COLOUR = "#f5b83d";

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
    this.suggestions = []; // [{p1, p2, ...}] of this scan, best first
    this.picked = -1; // the suggestion the points came from (drawn as p1 and p2 only)
    this.enabled = false;
    this.showCloud = true;
    this.dragging = null;
    this.layers = []; // more overlays, each `draw(view)`, between the cloud and the clicks (coverage)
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
      this.suggestions = [];
      this.picked = -1;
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
    this.picked = -1;
    this.draw();
    this.onPick(this.p1, this.p2);
  }

  /** The console's suggestions for this view's scan, best first (drawn numbered 1, 2, …). */
  setSuggestions(list) {
    this.suggestions = list ?? [];
    this.picked = -1;
    this.draw();
  }

  /** Take suggestion `i` as p1 and p2 (still draggable). */
  pickSuggestion(i) {
    const g = this.suggestions[i];
    this.p1 = [...g.p1];
    this.p2 = [...g.p2];
    this.picked = i;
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
    this.picked = -1;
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
    for (const layer of this.layers) layer.draw(view);
    view.imageSpace();
    if (this.plan && this.cam && T && this.plan.scan_id === this.scan.id) this.drawPlan(T);
    this.drawSuggestions();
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

  /** Each suggestion as a thin line between its two points, its rank at the p1 end. */
  drawSuggestions() {
    const { view } = this;
    const ctx = view.ctx;
    ctx.font = `bold ${view.px(11)}px system-ui, sans-serif`;
    ctx.textAlign = "center";
    ctx.textBaseline = "middle";
    this.suggestions.forEach((g, i) => {
      if (i === this.picked) return;
      const [a, b] = [g.p1, g.p2];
      ctx.strokeStyle = "rgba(5, 8, 11, 0.7)";
      ctx.lineWidth = view.px(3.5);
      ctx.beginPath();
      ctx.moveTo(a[0], a[1]);
      ctx.lineTo(b[0], b[1]);
      ctx.stroke();
      ctx.strokeStyle = SUGGESTION_COLOUR;
      ctx.lineWidth = view.px(1.5);
      ctx.stroke();
      for (const p of [a, b]) {
        ctx.fillStyle = SUGGESTION_COLOUR;
        ctx.beginPath();
        ctx.arc(p[0], p[1], view.px(2.5), 0, 2 * Math.PI);
        ctx.fill();
      }
      // The rank beside p1, away from the line.
      const d = [a[0] - b[0], a[1] - b[1]];
      const n = Math.hypot(d[0], d[1]) || 1;
      const lx = a[0] + (d[0] / n) * view.px(10);
      const ly = a[1] + (d[1] / n) * view.px(10);
      ctx.fillStyle = SUGGESTION_COLOUR;
      ctx.beginPath();
      ctx.arc(lx, ly, view.px(7), 0, 2 * Math.PI);
      ctx.fill();
      ctx.fillStyle = "#05080b";
      ctx.fillText(String(i + 1), lx, ly + view.px(0.5));
    });
    ctx.textAlign = "start";
    ctx.textBaseline = "alphabetic";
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
