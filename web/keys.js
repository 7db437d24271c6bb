// Space is the e-stop from anywhere on the page, and never also presses the focused control
// (a focused Approve or Confirm must not be activated by it): the key is swallowed on its
// way down, before any element sees it, both on press and on release.

function isSpace(e) {
  return e.code === "Space" || e.key === " " || e.key === "Spacebar";
}

/** Call `onStop` once per press of Space (not on its auto-repeat). */
export function wireKeys(onStop) {
  window.addEventListener("keydown", (e) => {
    if (!isSpace(e)) return;
    e.preventDefault();
    e.stopImmediatePropagation();
    if (!e.repeat) onStop();
  }, true);
  for (const type of ["keyup", "keypress"]) {
    window.addEventListener(type, (e) => {
      if (!isSpace(e)) return;
      e.preventDefault();
      e.stopImmediatePropagation();
    }, true);
  }
}
