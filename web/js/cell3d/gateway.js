// The robot gateway as the page sees it: its state pushed on /ws/robot_gateway/state (through the frontend,
// robot_gateway_ws_rate messages a second) and the CRTK commands of its REST API (services/robot_gateway/api.py).
//
// One socket for the whole page, opened by the first subscriber and closed by the last one: the safety bar
// (on every view) and the cell view share it. Only this module talks to the gateway; views read the store.
import { get, post, socket } from "../api.js";
import { Store } from "../store.js";

/** {message: the newest state (arms, switches, collision, last_stop, online, control) or null,
 *  connected: bool, reason: why not, rate: messages per second over the last second, count} */
export const gatewayState = new Store({ message: null, connected: false, reason: "connecting", rate: 0, count: 0 });

let close = null;
let users = 0;
let window0 = 0;
let inWindow = 0;

function onMessage(message) {
  const now = performance.now();
  inWindow += 1;
  let { rate } = gatewayState.get();
  if (now - window0 >= 1000) {
    rate = (inWindow * 1000) / (now - window0);
    window0 = now;
    inWindow = 0;
  }
  const prev = gatewayState.get();
  gatewayState.set({ ...prev, message, connected: true, reason: null, rate, count: prev.count + 1 });
}

function onStatus(status, reason) {
  gatewayState.set({ ...gatewayState.get(), connected: status === "open", reason: status === "open" ? null : reason });
}

/** Subscribe to the gateway's state; returns the unsubscribe function (the last one closes the socket). */
export function watchGateway(listener) {
  users += 1;
  if (!close) {
    window0 = performance.now();
    inWindow = 0;
    close = socket("/ws/robot_gateway/state", onMessage, onStatus);
  }
  const off = gatewayState.subscribe(listener);
  return () => {
    off();
    users -= 1;
    if (users === 0 && close) {
      close();
      close = null;
    }
  };
}

export const arms = () => get("/api/robot_gateway/arms");
export const arm = (name) => get(`/api/robot_gateway/arms/${encodeURIComponent(name)}`);
export const switches = () => get("/api/robot_gateway/switches");

/** enable, disable, pause, resume, home, reset, hold: the arm's state after it (409 / 422 / 503 as ApiError). */
export const command = (name, what) => post(`/api/robot_gateway/arms/${encodeURIComponent(name)}/${what}`);
export const moveJp = (name, position) => post(`/api/robot_gateway/arms/${encodeURIComponent(name)}/move_jp`, { position });
export const jaw = (name, angle) => post(`/api/robot_gateway/arms/${encodeURIComponent(name)}/jaw`, { angle });
export const stopAll = () => post("/api/robot_gateway/stop");

/** The arm ``name`` of a state message, or null. */
export function armOf(message, name) {
  return message?.arms?.find((a) => a.arm === name) ?? null;
}

/** Part names ("arm1/link4") of the gateway's newest collision refusals: "<a> would hit <b> (and n more pairs)". */
export function collisionParts(message) {
  const out = new Set();
  for (const a of message?.arms ?? []) {
    const r = a.last_rejection;
    if (!r || r.code !== "collision") continue;
    for (const m of r.reason.matchAll(/([A-Za-z0-9_-]+\/[A-Za-z0-9_]+)/g)) out.add(m[1]);
  }
  return out;
}
