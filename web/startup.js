// What the page reads once its token is accepted: the console's settings for the page
// (GET /api/ui), the camera, and the newest scan with its newest plan.

import { get } from "./api.js";
import { el } from "./dom.js";
import { showPlan } from "./grasps.js";
import { setUpManual } from "./manual.js";
import { loadScan } from "./scan_panel.js";
import { setUpSim } from "./sim.js";
import { s } from "./state.js";
import { camera, grasp } from "./widgets.js";

export async function setUp() {
  const [ui, cam, scans, grasps] = await Promise.all([get("/api/ui"), get("/api/camera"), get("/api/scans"), get("/api/grasps")]);
  s.ui = ui;
  s.cam = cam;
  camera.setCamera(cam);
  grasp.setCamera(cam);
  el("speed").value = String(ui.scan_speed_rad_s);
  el("slab").value = String(Math.round(ui.slab_width_m * 1000));
  setUpManual(ui);
  setUpSim(ui);
  const last = scans.at(-1);
  if (last) {
    await loadScan(last.id);
    const plan = grasps.filter((g) => g.scan_id === last.id).at(-1);
    if (plan) showPlan(plan);
  }
}
