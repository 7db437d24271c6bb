// The console's REST API and websocket, as this page uses them: the operator token from the
// page's own ?token=, and a random client id that names this page for the control lease.

export const token = new URLSearchParams(window.location.search).get("token") ?? "";

function randomId() {
  const bytes = new Uint8Array(8);
  window.crypto.getRandomValues(bytes);
  return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
}

// One id per page load: a second tab is a second client (read-only while this one holds control).
export const clientId = randomId();

export class ApiError extends Error {
  constructor(status, code, message) {
    super(message);
    this.status = status;
    this.code = code;
  }
}

function headers(json) {
  const h = { Authorization: `Bearer ${token}`, "X-Seagrasp-Client": clientId };
  if (json) h["Content-Type"] = "application/json";
  return h;
}

async function fail(response) {
  let code = `http_${response.status}`;
  let message = `${response.status} ${response.statusText}`;
  try {
    const body = await response.json();
    code = body.error?.code ?? code;
    message = body.error?.message ?? message;
  } catch {
    // not JSON: keep the status line
  }
  return new ApiError(response.status, code, message);
}

/** JSON request; resolves to the parsed body, rejects with an ApiError saying what was wrong. */
export async function request(method, path, body) {
  const response = await fetch(path, {
    method,
    headers: headers(body !== undefined),
    body: body === undefined ? undefined : JSON.stringify(body),
    cache: "no-store",
  });
  if (!response.ok) throw await fail(response);
  return response.status === 204 ? null : response.json();
}

export const get = (path) => request("GET", path);
export const post = (path, body) => request("POST", path, body);

/** A binary resource (scan view, cloud) as an ArrayBuffer or Blob. */
export async function fetchBinary(path, as = "blob") {
  const response = await fetch(path, { headers: headers(false), cache: "no-store" });
  if (!response.ok) throw await fail(response);
  return as === "blob" ? response.blob() : response.arrayBuffer();
}

export function socketUrl() {
  const scheme = window.location.protocol === "https:" ? "wss" : "ws";
  // ack=1: the console sends the next frame once this page has drawn the last one.
  const q = new URLSearchParams({ token, client: clientId, ack: "1" });
  return `${scheme}://${window.location.host}/ws?${q}`;
}
