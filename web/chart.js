// Vehicle displacement over time (X, Y [mm], yaw [deg]) like the paper's Fig. 8: the driver's
// navigation (solid) and, for the newest scan, the tracker's estimate (dashed).

const WINDOW_S = 60;
const STRIPS = [
  { key: "x", label: "X", unit: "mm", scale: 1000, min: 10 },
  { key: "y", label: "Y", unit: "mm", scale: 1000, min: 10 },
  { key: "yaw", label: "yaw", unit: "°", scale: 180 / Math.PI, min: 1 },
];
const NAV = "#3fc1c9";
const EST = "#ffb13b";

export class DriftChart {
  constructor(canvas) {
    this.canvas = canvas;
    this.ctx = canvas.getContext("2d");
    this.nav = []; // {t, x, y, yaw} robot time [s], world [m, rad]
    this.estimate = []; // {t, x, y, yaw} same, vehicle displacement from the tracker
    this.reference = null; // {t, x, y, yaw}: displacements are from this pose
    this.dirty = true;
    new ResizeObserver(() => this.resize()).observe(canvas.parentElement);
  }

  resize() {
    const box = this.canvas.parentElement.getBoundingClientRect();
    const dpr = window.devicePixelRatio || 1;
    this.canvas.style.width = `${Math.floor(box.width)}px`;
    this.canvas.style.height = `${Math.floor(box.height)}px`;
    this.canvas.width = Math.max(1, Math.floor(box.width * dpr));
    this.canvas.height = Math.max(1, Math.floor(box.height * dpr));
    this.dirty = true;
    this.draw();
  }

  addNav(t, v) {
    const last = this.nav[this.nav.length - 1];
    if (last && t < last.t) this.nav = []; // the robot's clock restarted (sim reset)
    if (last && t - last.t < 0.05) return;
    this.nav.push({ t, x: v.x, y: v.y, yaw: v.yaw });
    while (this.nav.length && this.nav[0].t < t - WINDOW_S) this.nav.shift();
    this.dirty = true;
  }

  /** The scan's start (robot time, nav pose there) and the tracker's vehicle poses. */
  setScan(startT, estimate) {
    this.estimate = estimate;
    if (startT !== null) {
      const at = this.nav.find((s) => s.t >= startT);
      this.reference = estimate.length ? { t: startT, ...estimate[0] } : at ?? null;
    }
    this.dirty = true;
  }

  draw() {
    if (!this.dirty) return;
    this.dirty = false;
    const { ctx, canvas } = this;
    const dpr = window.devicePixelRatio || 1;
    const W = canvas.width;
    const H = canvas.height;
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    ctx.clearRect(0, 0, W, H);
    if (!this.nav.length) return;
    const tEnd = this.nav[this.nav.length - 1].t;
    const tStart = tEnd - WINDOW_S;
    // Displacements from the scan's start pose if it is in view, else from the window's start.
    const ref = this.reference && this.reference.t >= this.nav[0].t - 1 ? this.reference : this.nav[0];
    const left = 54 * dpr;
    const right = 8 * dpr;
    const gap = 6 * dpr;
    const stripH = (H - 2 * gap - 14 * dpr) / 3;
    const x = (t) => left + ((t - tStart) / WINDOW_S) * (W - left - right);
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    STRIPS.forEach((s, i) => {
      const top = i * (stripH + gap);
      const value = (p) => (s.key === "yaw" ? wrap(p.yaw - ref.yaw) : p[s.key] - ref[s.key]) * s.scale;
      const series = [this.nav, this.estimate.filter((p) => p.t >= tStart)];
      let span = s.min;
      for (const list of series) for (const p of list) span = Math.max(span, Math.abs(value(p)) * 1.15);
      const y = (val) => top + stripH / 2 - (val / span) * (stripH / 2);
      ctx.fillStyle = "#0a1016";
      ctx.fillRect(left, top, W - left - right, stripH);
      ctx.strokeStyle = "#1f2c38";
      ctx.lineWidth = 1;
      ctx.beginPath();
      ctx.moveTo(left, y(0));
      ctx.lineTo(W - right, y(0));
      ctx.stroke();
      ctx.fillStyle = "#a9b8c4";
      ctx.textBaseline = "middle";
      ctx.fillText(`${s.label}`, 6 * dpr, top + stripH / 2 - 7 * dpr);
      ctx.fillStyle = "#7f909e";
      ctx.fillText(`±${fmt(span)} ${s.unit}`, 6 * dpr, top + stripH / 2 + 8 * dpr);
      this.line(series[0], x, (p) => y(value(p)), NAV, []);
      this.line(series[1], x, (p) => y(value(p)), EST, [5 * dpr, 3 * dpr]);
    });
    ctx.fillStyle = "#7f909e";
    ctx.textBaseline = "bottom";
    ctx.fillText(`last ${WINDOW_S} s of robot time`, left, H);
    ctx.fillStyle = NAV;
    ctx.fillText("— navigation", W - 190 * dpr, H);
    ctx.fillStyle = EST;
    ctx.fillText("- - scan estimate", W - 100 * dpr, H);
  }

  line(points, x, y, color, dash) {
    if (points.length < 2) return;
    const { ctx } = this;
    ctx.strokeStyle = color;
    ctx.lineWidth = 1.6 * (window.devicePixelRatio || 1);
    ctx.setLineDash(dash);
    ctx.beginPath();
    points.forEach((p, i) => (i ? ctx.lineTo(x(p.t), y(p)) : ctx.moveTo(x(p.t), y(p))));
    ctx.stroke();
    ctx.setLineDash([]);
  }
}

function wrap(a) {
  return Math.atan2(Math.sin(a), Math.cos(a));
}

function fmt(v) {
  return v >= 10 ? v.toFixed(0) : v.toFixed(1);
}
