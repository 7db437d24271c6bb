// Small helpers for the page's elements and texts: each writes only when something changed.

import { ApiError } from "./api.js";

export const el = (id) => document.getElementById(id);

export function fixed(value, digits) {
  return Number.isFinite(value) ? value.toFixed(digits) : "–";
}

export function setText(node, text) {
  if (node.textContent !== text) node.textContent = text;
}

/** Enable or disable a button, its title saying why (unless the button keeps its own). */
export function enable(id, on, why = "") {
  const b = el(id);
  const disabled = !on;
  if (b.disabled !== disabled) b.disabled = disabled;
  if (b.title !== why && !b.dataset.fixedTitle) b.title = why;
}

export function show(id, on) {
  const node = el(id);
  const hidden = !on;
  if (node.hidden !== hidden) node.hidden = hidden;
}

export function setMsg(id, text, level = "") {
  const node = el(id);
  setText(node, text);
  node.className = `msg ${level}`;
}

/** A failed request in words: the console's own message, or that it did not answer. */
export function describe(err) {
  if (err instanceof ApiError) return err.message;
  return `no answer from the console (${err.message ?? err})`;
}

/** A record's error without a leading repeat of its status ("aborted: emergency stop"). */
export function reason(r) {
  const text = r.error ?? "no reason given";
  return text.startsWith(`${r.status}: `) ? text.slice(r.status.length + 2) : text;
}
