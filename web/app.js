// The operator page: live camera, scan, grasp picking and planning, approval, e-stop, manual
// commands and telemetry, over the REST API and the websocket. Authenticated by the ?token=
// of the page's own URL; this page is one client of the control lease (see api.js).
//
// This module only wires the others: each panel renders from the shared state (state.js),
// the websocket's events reach their handlers through one table (events.js).

import { token } from "./api.js";
import { renderCalibration, wireCalibration } from "./calibration.js";
import { wireCoverage } from "./coverage.js";
import { el, setText } from "./dom.js";
import { HANDLERS } from "./events.js";
import { renderExecute, wireExecute } from "./execute_panel.js";
import { onFrameBlob, wireCamera } from "./frames.js";
import { renderGraspPoints, wireGraspPanel } from "./grasp_panel.js";
import { wireKeys } from "./keys.js";
import { renderManual, wireManual } from "./manual.js";
import { renderMarking, wireMarking } from "./marking.js";
import { renderRelocalisation } from "./relocalisation.js";
import { renderScan, wireScan } from "./scan_panel.js";
import { renderSim, wireSim } from "./sim.js";
import { connect, setLink } from "./socket.js";
import { setUp } from "./startup.js";
import { onRender, render } from "./state.js";
import { renderSweeps } from "./sweeps_panel.js";
import { onTelemetry } from "./telemetry.js";
import { emergencyStop, renderTopbar, wireTopbar } from "./topbar.js";
import { chart } from "./widgets.js";

for (const fn of [renderTopbar, renderSim, renderScan, renderMarking, renderSweeps, renderCalibration,
  renderGraspPoints, renderExecute, renderRelocalisation, renderManual]) onRender(fn);

wireTopbar();
wireCamera();
wireScan();
wireMarking();
wireCoverage();
wireCalibration();
wireGraspPanel();
wireExecute();
wireManual();
wireSim();
wireKeys(emergencyStop);
window.setInterval(() => chart.draw(), 250);

if (!token) {
  el("auth-error").hidden = false;
  setLink("bad", "no token");
  setText(el("camera-empty"), "no camera without a valid token");
} else {
  connect({ setUp, onState: onTelemetry, handlers: HANDLERS, onBinary: onFrameBlob });
}
render();
