// Every call to the services goes through here: one origin (the frontend), errors as ApiError.
//
// The services answer a refusal with {"error", "message", "field"?} (shared/errors.py) or FastAPI's
// validation list {"detail": [{"loc", "msg"}]}; ApiError carries the message a person should read and the
// field it names, so a view can show it next to the input.

export class ApiError extends Error {
  constructor(status, message, field = null, body = null) {
    super(message);
    this.status = status;
    this.field = field;
    this.body = body;
  }
}

function explain(status, body) {
  if (body && typeof body === "object") {
    if (typeof body.message === "string") return [body.message, body.field ?? null];
    if (Array.isArray(body.detail)) {
      const first = body.detail[0] || {};
      const loc = (first.loc || []).filter((p) => p !== "body").join(".");
      return [`${loc ? `${loc}: ` : ""}${first.msg || "invalid request"}`, loc || null];
    }
    if (typeof body.detail === "string") return [body.detail, null];
  }
  return [`HTTP ${status}`, null];
}

/** ``path`` below the frontend: "/api/robot_gateway/arms" or "/api/cell". */
export async function request(path, { method = "GET", body, signal, raw = false } = {}) {
  const init = { method, signal, headers: {} };
  if (body !== undefined) {
    if (body instanceof Blob || body instanceof ArrayBuffer || typeof body === "string") {
      init.body = body;
    } else {
      init.body = JSON.stringify(body);
      init.headers["content-type"] = "application/json";
    }
  }
  let response;
  try {
    response = await fetch(path, init);
  } catch (exc) {
    if (exc.name === "AbortError") throw exc;
    throw new ApiError(0, `the frontend cannot be reached (${exc.message})`);
  }
  if (raw && response.ok) return response;
  const text = await response.text();
  let data = null;
  if (text) {
    try {
      data = JSON.parse(text);
    } catch {
      data = text;
    }
  }
  if (!response.ok) {
    const [message, field] = explain(response.status, data);
    throw new ApiError(response.status, message, field, data);
  }
  return data;
}

export const get = (path, opts) => request(path, { ...opts, method: "GET" });
export const post = (path, body, opts) => request(path, { ...opts, method: "POST", body });
export const put = (path, body, opts) => request(path, { ...opts, method: "PUT", body });
export const patch = (path, body, opts) => request(path, { ...opts, method: "PATCH", body });
export const del = (path, opts) => request(path, { ...opts, method: "DELETE" });

/**
 * A websocket below the frontend ("/ws/health", "/ws/robot_gateway/state") that reconnects after a drop.
 * ``onMessage`` gets each message parsed as JSON; ``onStatus`` gets "open", "closed" and the close reason.
 * Returns a function that closes it for good.
 */
export function socket(path, onMessage, onStatus = () => {}) {
  let ws = null;
  let closed = false;
  let retry = null;
  const open = () => {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    ws = new WebSocket(`${scheme}://${location.host}${path}`);
    ws.onopen = () => onStatus("open");
    ws.onmessage = (event) => onMessage(JSON.parse(event.data));
    ws.onclose = (event) => {
      onStatus("closed", event.reason || `code ${event.code}`);
      if (!closed) retry = setTimeout(open, 1000);
    };
  };
  open();
  return () => {
    closed = true;
    clearTimeout(retry);
    if (ws) ws.close();
  };
}

/** The ApiError a service's error ``body`` (parsed JSON) with HTTP ``status`` stands for: for requests made
 * without ``request`` (an XMLHttpRequest that reports upload progress). */
export function errorFrom(status, body) {
  const [message, field] = explain(status, body);
  return new ApiError(status, message, field, body);
}
