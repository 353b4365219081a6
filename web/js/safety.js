// The header's safety bar, on every view: the emergency stop and the foot switches of the master console
// (thesis 2.4), from GET /api/robot_gateway/switches and then the gateway's state websocket; the e-stop
// pressed in red, and a stop of every arm one click away.
//
// A bar that cannot see the gateway says so in red instead of showing the last states it knew as current.
// The elements are made once and updated in place: a state message (20 a second) never replaces the button
// under a pointer.
import { h, ensureStyle } from "./dom.js";
import { setClass, setText } from "./cell3d/panel.js";
import { attempt } from "./toast.js";
import { stopAll, switches as readSwitches, watchGateway } from "./cell3d/gateway.js";

export async function start() {
  const el = document.getElementById("safety");
  if (!el) return;
  ensureStyle("css/safety.css");
  el.classList.add("safety");
  const estop = h("span.estop.unknown", { dataset: { switch: "emergency_stop" }, text: "e-stop unknown" });
  const chips = h("span.switches");
  const note = h("span.stale", { hidden: true });
  const chip = new Map();
  el.append(estop, chips, note,
    h("button.danger.stop-all", { text: "Stop all", title: "controlled stop of every arm", on: { click: () => attempt(stopAll, "stop all") } }));

  let sw = null;
  function render(problem) {
    if (note.hidden !== !problem) note.hidden = !problem;
    setText(note, problem || "");
    if (!sw) {
      el.dataset.estop = "unknown";
      return;
    }
    const pressed = sw.emergency_stop ? "pressed" : "released";
    if (el.dataset.estop !== pressed) el.dataset.estop = pressed;
    setClass(estop, `estop ${pressed}`);
    setText(estop, sw.emergency_stop ? "E-STOP PRESSED" : "e-stop released");
    for (const [name, pressed] of Object.entries(sw.states)) {
      if (name === "emergency_stop") continue;
      if (!chip.has(name)) {
        const c = h("span.sw", { dataset: { switch: name }, text: name.replace("_", "/") });
        chip.set(name, c);
        chips.append(c);
      }
      const c = chip.get(name);
      setClass(c, `sw ${pressed ? "on" : "off"}`);
      const title = `${name}: ${pressed ? "pressed" : "released"}${sw.status && sw.status !== "OK" ? ` (switch box ${sw.status})` : ""}`;
      if (c.title !== title) c.title = title;
    }
  }
  try {
    sw = await readSwitches();
    render("");
  } catch (exc) {
    render(`switches: ${exc.message}`);
  }
  watchGateway((g) => {
    if (g.message?.switches) sw = g.message.switches;
    render(g.connected ? "" : `gateway state: ${g.reason ?? "not connected"}`);
  });
}
