// The alert list under the telemetry: newest first, a repeat of the newest not added twice.

import { el } from "./dom.js";

const MAX_ALERTS = 6;

/** Add an alert; `level` is ok, warn or bad. */
export function alertMsg(level, text) {
  const list = el("alerts");
  const first = list.firstElementChild;
  if (first && first.dataset.text === text) return;
  const item = document.createElement("li");
  item.className = `alert alert-${level}`;
  item.dataset.text = text;
  const time = new Date().toLocaleTimeString([], { hour12: false });
  item.innerHTML = "<time></time> <span></span>";
  item.firstChild.textContent = time;
  item.lastChild.textContent = text;
  list.prepend(item);
  while (list.children.length > MAX_ALERTS) list.lastElementChild.remove();
}
