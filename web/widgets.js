// The page's three drawings, one of each: the live camera, the grasp view and the drift chart.

import { CameraView } from "./camera_view.js";
import { DriftChart } from "./chart.js";
import { el } from "./dom.js";
import { GraspView } from "./grasp_view.js";
import { render } from "./state.js";

export const camera = new CameraView(el("camera"));
export const grasp = new GraspView(el("grasp"), () => render());
export const chart = new DriftChart(el("chart"));
