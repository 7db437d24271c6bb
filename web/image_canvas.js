// What both image views draw with: a canvas fitted to an image's aspect ratio, a cloud
// projected into an offscreen layer, the height colours of a cloud, and frame axes.

import { projectAll } from "./geometry.js";

/**
 * A canvas showing an image of W x H pixels, fitted into its container with the image's aspect
 * ratio (no letterbox inside the element, so a click maps straight to a pixel). Drawing uses
 * image coordinates: OpenCV's, pixel centres at integers.
 */
export class ImageCanvas {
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
export class CloudLayer {
  constructor() {
    this.canvas = document.createElement("canvas");
    this.ctx = this.canvas.getContext("2d");
    this.uv = new Float32Array(0);
  }

  /** `raw`: the layer goes over the camera's raw image (its lens applied), else its pinhole view. */
  render(cam, T_world_camera, cloud, width, height, fade = 1, raw = false) {
    if (this.canvas.width !== width || this.canvas.height !== height) {
      this.canvas.width = width;
      this.canvas.height = height;
      this.image = this.ctx.createImageData(width, height);
    }
    const data = this.image.data;
    data.fill(0);
    if (this.uv.length < cloud.count * 2) this.uv = new Float32Array(cloud.count * 2);
    projectAll(cam, T_world_camera, cloud.points, this.uv, raw);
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

export function drawAxes(ctx, origin, tips, lineWidth) {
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
