// The live camera view: the newest frame with toggled overlays (the scan's cloud reprojected
// from the live camera pose, the sweep's stripe peaks and tracked template).

import { CloudLayer, ImageCanvas, drawAxes } from "./image_canvas.js";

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
