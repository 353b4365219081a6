// Status at a glance: the services with their last heartbeat and what degrades them, the cell's arms with
// their CRTK state and, for an arm in FAULT, its reason; a fault is red, never the colour of "ok".
import { get, socket } from "../api.js";
import { h, clear, ensureStyle } from "../dom.js";

export const title = "Status";

function cell(text, cls) {
  return h("td", { class: cls, text });
}

function ago(seconds) {
  if (seconds < 60) return `${seconds.toFixed(1)} s ago`;
  if (seconds < 3600) return `${Math.floor(seconds / 60)} min ago`;
  return `${(seconds / 3600).toFixed(1)} h ago`;
}

function uptime(started) {
  const s = Math.max(0, Date.now() / 1000 - started);
  if (s < 120) return `${s.toFixed(0)} s`;
  if (s < 7200) return `${(s / 60).toFixed(0)} min`;
  return `${(s / 3600).toFixed(1)} h`;
}

/** The service's status cell: "ok" in green; a degraded service's reason, or a missing heartbeat, in red. */
function statusCell(s) {
  if (!s.alive) return cell(`no heartbeat for ${ago(s.age).replace(" ago", "")}`, "dead");
  return s.status === "ok" ? cell("ok", "alive") : cell(s.status, "fault");
}

function renderServices(body, services) {
  clear(body, ...services.map((s) => h("tr", { dataset: { service: s.service }, class: s.alive && s.status === "ok" ? "" : "bad" },
    cell(s.service),
    statusCell(s),
    cell(String(s.pid)),
    cell(s.host || "—"),
    cell(uptime(s.started)),
    cell(ago(s.age)))));
}

const STATE_CLASS = { ENABLED: "alive", PAUSED: "warn", DISABLED: "muted", FAULT: "fault" };

function renderArms(rows, gateway) {
  const byName = new Map((gateway?.arms || []).map((a) => [a.arm, a]));
  for (const [name, row] of rows) {
    const a = byName.get(name);
    const state = row.querySelector(".state");
    const reason = row.querySelector(".reason");
    if (!a) {
      state.textContent = gateway ? "not driven" : "gateway unreachable";
      state.className = "state muted";
      reason.textContent = "";
      row.classList.remove("bad");
      continue;
    }
    state.textContent = a.state + (a.state === "ENABLED" && !a.is_homed ? " (not homed)" : "");
    state.className = `state ${STATE_CLASS[a.state] || ""}`;
    const port = a.port ? (a.port.inserted ? `inserted through ${a.port.port}` : `above ${a.port.port}`) : "";
    reason.textContent = a.fault || (a.last_rejection ? `last refusal: ${a.last_rejection.reason}` : port);
    reason.className = `reason ${a.fault ? "fault" : "muted"}`;
    row.classList.toggle("bad", a.state === "FAULT");
  }
}

export async function mount(root) {
  ensureStyle("css/status.css");
  const services = h("tbody");
  const arms = h("tbody");
  const name = h("span.muted");
  const description = h("p.muted");
  const gatewayNote = h("p.muted", { id: "gateway-note" });
  root.append(
    h("section", {},
      h("h2", { text: "Services" }),
      h("table", { id: "services" },
        h("thead", {}, h("tr", {}, ["service", "status", "pid", "host", "up", "last heartbeat"].map((t) => h("th", { text: t })))),
        services)),
    h("section", {},
      h("h2", {}, "Cell ", name),
      description,
      h("table", { id: "arms" },
        h("thead", {}, h("tr", {}, ["arm", "model", "role", "instrument", "port", "controller", "state", "reason"]
          .map((t) => h("th", { text: t })))),
        arms),
      gatewayNote),
  );
  const health = await get("/api/health");
  renderServices(services, health.data);
  const c = await get("/api/cell");
  name.textContent = c.name;
  description.textContent = c.description;
  const rows = new Map();
  for (const a of c.arms) {
    const row = h("tr", { dataset: { arm: a.name } },
      cell(a.name), cell(a.model), cell(a.role), cell(a.instrument ? a.instrument.kind : "—"), cell(a.port || "—"),
      cell(`${a.controller.protocol} ${a.controller.host}:${a.controller.port}`),
      h("td.state.muted", { text: "…" }), h("td.reason"));
    rows.set(a.name, row);
    arms.append(row);
  }
  const closeHealth = socket("/ws/health", (msg) => renderServices(services, msg.data));
  const closeState = socket("/ws/robot_gateway/state", (msg) => {
    renderArms(rows, msg);
    gatewayNote.textContent = msg.control && msg.control.running === false
      ? `the gateway's control process does not run: ${msg.control.failure || "no reason given"}` : "";
    gatewayNote.className = gatewayNote.textContent ? "fault" : "muted";
  }, (status, reason) => {
    if (status === "closed") {
      renderArms(rows, null);
      gatewayNote.textContent = `no state from the robot gateway (${reason})`;
      gatewayNote.className = "fault";
    }
  });
  return () => {
    closeHealth();
    closeState();
  };
}
