// The scan's coverage over its 2D view (`GET /api/scans/{id}/coverage`): which cells of the
// box have cloud points (lit, left clear), which the stripe swept without a point (shadow:
// hidden from the laser or the camera, in a warning colour) and which it never reached
// (unswept: hatched), with the fractions in words. Read once the scan ends, and every few
// seconds while it runs.

import { ApiError, get } from "./api.js";
import { describe, el, setText } from "./dom.js";
import { grasp } from "./widgets.js";

const RUNNING_REFRESH_MS = 3000; // re-read a running scan's coverage this often
const SHADOW_FILL = "rgba(255, 64, 32, 0.5)";
const UNSWEPT_DIM = "rgba(5, 8, 11, 0.45)";
const HATCH_CSS_PX = 7; // spacing of the unswept cells' hatching
const SOURCE_WORDS = { roi_object: "the marked box", object: "the object", view: "the view" };

const pct = (f) => `${Math.round(100 * f)} %`;

/** The coverage map as a grasp-view layer; `map` is the route's body (or null). */
class CoverageLayer {
  constructor() {
    this.map = null;
    this.scanId = null;
    this.visible = true;
    this.hatch = null;
  }

  /** A hatching pattern in canvas units (the same on screen whatever the image's scale). */
  pattern(ctx) {
    const dpr = window.devicePixelRatio || 1;
    const n = Math.max(4, Math.round(HATCH_CSS_PX * dpr));
    if (this.hatch?.n === n) return this.hatch.pattern;
    const tile = document.createElement("canvas");
    tile.width = n;
    tile.height = n;
    const t = tile.getContext("2d");
    t.fillStyle = UNSWEPT_DIM;
    t.fillRect(0, 0, n, n);
    t.strokeStyle = "rgba(200, 210, 220, 0.55)";
    t.lineWidth = Math.max(1, dpr);
    t.beginPath();
    t.moveTo(0, n);
    t.lineTo(n, 0);
    t.moveTo(-1, 1);
    t.lineTo(1, -1);
    t.moveTo(n - 1, n + 1);
    t.lineTo(n + 1, n - 1);
    t.stroke();
    this.hatch = { n, pattern: ctx.createPattern(tile, "repeat") };
    return this.hatch.pattern;
  }

  draw(view) {
    const m = this.map;
    if (!this.visible || !m || !Array.isArray(m.cells) || !Array.isArray(m.box)) return;
    const ctx = view.ctx;
    const k = view.scale;
    const [bx, by, bw, bh] = m.box;
    const cell = m.cell_px;
    // Canvas units (pixel u spans u .. u + 1 times the scale), so the hatching keeps its size.
    ctx.setTransform(1, 0, 0, 1, 0, 0);
    const hatch = this.pattern(ctx);
    m.cells.forEach((row, r) => {
      const y0 = by + r * cell;
      const y1 = Math.min(y0 + cell, by + bh);
      for (let c = 0; c < row.length; c += 1) {
        const kind = row[c];
        if (kind === "L") continue;
        const x0 = bx + c * cell;
        const x1 = Math.min(x0 + cell, bx + bw);
        ctx.fillStyle = kind === "S" ? SHADOW_FILL : hatch;
        ctx.fillRect(x0 * k, y0 * k, (x1 - x0) * k, (y1 - y0) * k);
      }
    });
    ctx.strokeStyle = "rgba(255, 255, 255, 0.75)";
    ctx.lineWidth = Math.max(1, window.devicePixelRatio || 1);
    ctx.setLineDash([4 * ctx.lineWidth, 3 * ctx.lineWidth]);
    ctx.strokeRect(bx * k, by * k, bw * k, bh * k);
    ctx.setLineDash([]);
  }
}

export const coverage = new CoverageLayer();

let routeMissing = false; // this console has no coverage route: not asked again
let loading = false;
let again = null; // a scan status that came while a read was in flight: read after it
let readAt = 0;
let finalFor = null; // the scan whose coverage after its end is shown (not read again)

/** The coverage of `scan` (its status), read when due: once after it ends, every few seconds
 * while it runs. A console without the route, or a scan without a view yet, shows none. */
export async function loadCoverage(scan) {
  if (coverage.scanId !== scan.id) {
    coverage.map = null;
    coverage.scanId = scan.id;
    finalFor = null;
    renderCoverage("");
  }
  const running = scan.status === "running";
  if (routeMissing || !scan.T_world_camera || finalFor === scan.id) return;
  if (loading) {
    again = scan; // the end of a scan must not be lost behind a read of it running
    return;
  }
  if (running && performance.now() - readAt < RUNNING_REFRESH_MS) return;
  loading = true;
  readAt = performance.now();
  try {
    const map = await get(`/api/scans/${scan.id}/coverage`);
    if (coverage.scanId !== scan.id) return;
    coverage.map = map;
    if (!running) finalFor = scan.id;
    renderCoverage("");
  } catch (err) {
    if (err instanceof ApiError && err.status === 404 && err.message.startsWith("no route")) routeMissing = true;
    else if (!running && coverage.scanId === scan.id) {
      finalFor = scan.id;
      renderCoverage(`coverage: ${describe(err)}`);
    }
  } finally {
    loading = false;
    const next = again;
    again = null;
    if (next) loadCoverage(next);
  }
}

/** The scene was rebuilt: no coverage until the next scan. */
export function forgetCoverage() {
  again = null;
  coverage.map = null;
  coverage.scanId = null;
  finalFor = null;
  renderCoverage("");
}

/** The fractions in words beside the toggle (or why there are none), and the view redrawn. */
function renderCoverage(error) {
  const m = coverage.map;
  const node = el("coverage-text");
  const canvas = el("grasp");
  if (m) {
    const where = SOURCE_WORDS[m.box_source] ?? "the box";
    setText(node, `${where}: ${pct(m.lit_fraction)} lit · ${pct(m.shadow_fraction)} in shadow · `
      + `${pct(m.unswept_fraction)} not swept`);
    node.title = "lit: the cloud has points there; shadow (red): the stripe swept it but it was hidden "
      + "from the laser or the camera; not swept (hatched): the stripe never reached it";
    canvas.dataset.coverage = [m.lit_fraction, m.shadow_fraction, m.unswept_fraction].join(",");
  } else {
    setText(node, error);
    node.title = "";
    delete canvas.dataset.coverage;
  }
  el("coverage-toggle").hidden = !m;
  grasp.draw();
}

export function wireCoverage() {
  grasp.layers.push(coverage);
  el("ov-grasp-coverage").addEventListener("change", (e) => {
    coverage.visible = e.target.checked;
    grasp.draw();
  });
}
