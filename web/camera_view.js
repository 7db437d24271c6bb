// The live camera view: the newest frame with toggled overlays (the scan's cloud reprojected
// from the live camera pose, the sweep's stripe peaks and tracked template). The stream is
// the camera's raw image: the peaks come as raw pixels, the template's pose and the cloud
// (pinhole geometry of K, as the scan's view) go through the lens (`/api/camera` distortion).

import { distortPixel, hasLens } from "./geometry.js";
import { CloudLayer, ImageCanvas } from "./image_canvas.js";

const OUTLINE_STEPS = 12; // samples per side of the template's outline through the lens
const AXIS_COLOURS = ["#ff5a5a", "#4ee07a"];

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
    this.layers = []; // more overlays, each `draw(view)`, over the rest (the marked box)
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
      ctx.drawImage(this.layer.render(this.cam, this.T_world_camera, this.cloud, view.width, view.height, 0.85, true), 0, 0);
    }
    const f = this.scanFrame;
    if (f) {
      view.imageSpace();
      if (this.overlays.peaks && f.peaks.length) {
        ctx.fillStyle = "#ff3df0";
        const r = view.px(1.6);
        for (const [u, v] of f.peaks) ctx.fillRect(u - r, v - r, 2 * r, 2 * r);
      }
      if (this.overlays.template && f.template && f.template.w) this.drawTemplate(f);
    }
    for (const layer of this.layers) layer.draw(view);
  }

  /** The tracked floor patch (its pose in pinhole pixels of K) where the raw image shows it. */
  drawTemplate(f) {
    const { view } = this;
    const ctx = view.ctx;
    const { x, y, theta, w, h } = f.template;
    const c = Math.cos(theta);
    const s = Math.sin(theta);
    const lens = this.cam && hasLens(this.cam);
    // Template-centred (px, py) -> the stream's pixel.
    const at = (px, py) => {
      const p = [x + c * px - s * py, y + s * px + c * py];
      return lens ? distortPixel(this.cam, p) : p;
    };
    const path = (pts) => {
      ctx.beginPath();
      pts.forEach(([u, v], i) => (i ? ctx.lineTo(u, v) : ctx.moveTo(u, v)));
    };
    const corners = [[-w / 2, -h / 2], [w / 2, -h / 2], [w / 2, h / 2], [-w / 2, h / 2]];
    const outline = [];
    corners.forEach(([ax, ay], i) => {
      const [bx, by] = corners[(i + 1) % 4];
      for (let k = 0; k < OUTLINE_STEPS; k += 1) {
        const t = k / OUTLINE_STEPS;
        outline.push(at(ax + t * (bx - ax), ay + t * (by - ay)));
      }
    });
    ctx.strokeStyle = f.converged ? "#ffd23f" : "#ff5a5a";
    ctx.lineWidth = view.px(2);
    ctx.setLineDash(f.converged ? [] : [view.px(6), view.px(4)]);
    path(outline);
    ctx.closePath();
    ctx.stroke();
    ctx.setLineDash([]);
    const a = Math.min(w, h) * 0.35;
    [[a, 0], [0, a]].forEach(([ax, ay], i) => {
      ctx.strokeStyle = AXIS_COLOURS[i];
      path([0, 0.5, 1].map((t) => at(t * ax, t * ay)));
      ctx.stroke();
    });
  }
}
