// Every arm's panel side by side, without the 3-D view (thesis 3.4.1): for a quick look at all arms, and on
// machines where WebGL is slow. The same panels as the cell view's (cell3d/panel.js), fed by the same socket.
import { get } from "../api.js";
import { h, ensureStyle } from "../dom.js";
import { armPanel } from "../cell3d/panel.js";
import { armOf, watchGateway } from "../cell3d/gateway.js";

export const title = "Arms";

export async function mount(root) {
  ensureStyle("css/cell.css");
  const geometry = await get("/api/cell/geometry");
  const panels = geometry.arms.map((a) => [a.name, armPanel(a)]);
  const status = h("p.muted", { text: "connecting to the gateway…" });
  root.append(h("section.arms-view", {}, h("h2", {}, `Arms of cell ${geometry.cell} `, status),
    h("div.arm-grid", {}, panels.map(([, p]) => p.el))));
  return watchGateway((g) => {
    status.textContent = g.connected ? `${g.rate.toFixed(1)} states/s` : `gateway state: ${g.reason}`;
    status.className = g.connected ? "muted" : "dead";
    for (const [name, p] of panels) {
      const s = armOf(g.message, name);
      if (s) p.update(s);
    }
  });
}
