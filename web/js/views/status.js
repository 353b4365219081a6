// Status at a glance: the services with their last heartbeat, the cell's arms.
import { get, socket } from "../api.js";
import { h, clear } from "../dom.js";

export const title = "Status";

function cell(text, cls) {
  return h("td", { class: cls, text });
}

function renderServices(body, services) {
  clear(body, ...services.map((s) => h("tr", { dataset: { service: s.service } },
    cell(s.service),
    cell(s.alive ? s.status : "no heartbeat", s.alive ? "alive" : "dead"),
    cell(String(s.pid)),
    cell(`${s.age.toFixed(1)} s ago`))));
}

export async function mount(root) {
  const services = h("tbody");
  const arms = h("tbody");
  const name = h("span.muted");
  const description = h("p.muted");
  root.append(
    h("section", {},
      h("h2", { text: "Services" }),
      h("table", { id: "services" },
        h("thead", {}, h("tr", {}, ["service", "status", "pid", "last heartbeat"].map((t) => h("th", { text: t })))),
        services)),
    h("section", {},
      h("h2", {}, "Cell ", name),
      description,
      h("table", { id: "arms" },
        h("thead", {}, h("tr", {}, ["arm", "model", "role", "instrument", "port", "controller"].map((t) => h("th", { text: t })))),
        arms)),
  );
  const health = await get("/api/health");
  renderServices(services, health.data);
  const c = await get("/api/cell");
  name.textContent = c.name;
  description.textContent = c.description;
  clear(arms, ...c.arms.map((a) => h("tr", {},
    cell(a.name), cell(a.model), cell(a.role), cell(a.instrument ? a.instrument.kind : "—"), cell(a.port || "—"),
    cell(`${a.controller.protocol} ${a.controller.host}:${a.controller.port}`))));
  return socket("/ws/health", (msg) => renderServices(services, msg.data));
}
