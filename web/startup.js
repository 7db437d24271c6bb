// What the page reads once its token is accepted: who this token is (GET /api/me), the
// console's settings for the page (GET /api/ui), the robot (GET /api/robot), the camera, and the newest scan with its newest plan.

import { get } from "./api.js";
import { loadCalibration } from "./calibration.js";
import { el } from "./dom.js";
import { showPlan } from "./grasps.js";
import { setUpManual } from "./manual.js";
import { loadScan, setUpScan } from "./scan_panel.js";
import { setUpSim } from "./sim.js";
import { s } from "./state.js";
import { setUpJoints } from "./telemetry.js";
import { camera, grasp } from "./widgets.js";

export async function setUp() {
  const [me, ui, robot, cam, scans, grasps] = await Promise.all([
    get("/api/me"), get("/api/ui"), get("/api/robot"), get("/api/camera"), get("/api/scans"),
    get("/api/grasps"),
  ]);
  s.me = me;
  s.ui = ui;
  s.robot = robot;
  s.cam = cam;
  camera.setCamera(cam);
  grasp.setCamera(cam);
  setUpScan(ui, robot);
  el("slab").value = String(Math.round(ui.slab_width_m * 1000));
  setUpJoints(robot);
  setUpManual(ui, robot);
  setUpSim(ui);
  loadCalibration(); // not awaited: a console without calibration answers 404, said as such
  const last = scans.at(-1);
  if (last) {
    await loadScan(last.id);
    const plan = grasps.filter((g) => g.scan_id === last.id).at(-1);
    if (plan) showPlan(plan);
  }
}
