// The websocket's JSON events, one handler for each `type` the console sends (README,
// "Websocket"). A `frame` event announces the binary message (the JPEG) that follows it.

import { onFrameMeta } from "./frames.js";
import { onPick3d } from "./grasp_panel.js";
import { onGraspProgress } from "./grasps.js";
import { onScanFrame, onScanProgress } from "./scan_panel.js";
import { onReplayEndedEvent, onSimReset } from "./sim.js";
import { onTelemetry } from "./telemetry.js";
import { onControl, onStop } from "./topbar.js";

export const HANDLERS = Object.freeze({
  frame: onFrameMeta,
  telemetry: onTelemetry,
  control: onControl,
  stop: onStop,
  scan_progress: onScanProgress,
  scan_frame: onScanFrame,
  grasp_progress: onGraspProgress,
  sim_reset: onSimReset,
  replay_ended: onReplayEndedEvent,
  pick_3d: onPick3d,
});
