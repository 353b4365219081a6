// The live 3-D cell (thesis 3.4.3, the simulation environment's scene; fig. 5.7 for a data set's
// trajectories and events) with the arm panels beside it (thesis 3.4.1).
//
// The geometry comes once from GET /api/cell/geometry; the joints from the gateway's state websocket, at its
// publish rate; the scene is drawn on every animation frame (requestAnimationFrame) with the newest joints.
// What the view draws is exposed for tests and diagnosis as window.__aramisCell: the frame rate (stats), the
// joints each arm is drawn with, and drawnOrigin(arm, frame) read back from three.js.
import { get } from "../api.js";
import { h, clear, fmt, ensureStyle } from "../dom.js";
import { armPanel, setClass, setText } from "../cell3d/panel.js";
import { armOf, collisionParts, watchGateway } from "../cell3d/gateway.js";
import { EVENT_COLOURS, datasets, loadEvents, loadTrajectories } from "../cell3d/trajectories.js";

export const title = "Cell";

const THREAD_POLL_MS = 200;
const THREAD_RETRY_MS = 2000;
const STATE_CLASS = { ENABLED: "ok", DISABLED: "off", PAUSED: "warn", FAULT: "fault" };

export async function mount(root, { query }) {
  ensureStyle("css/cell.css");
  const geometry = await get("/api/cell/geometry");
  // three.js is loaded with the view, not with the shell: the other views never pay for it.
  const { CellScene } = await import("../cell3d/scene.js");

  const stage = h("div.stage", { "aria-label": "3-D cell" });
  const fps = h("span.fps.muted", { text: "— frames/s" });
  const rate = h("span.rate.muted", { text: "— states/s" });
  const presetButtons = ["overview", "endoscope", "top", "side"].map((name) =>
    h("button.preset", { text: name, dataset: { preset: name }, on: { click: () => scene.preset(name) || presetNote(name) } }));
  const collisionNote = h("p.collision", { hidden: true });
  // Faulted arms with their reasons, over the 3-D view itself (the arms are drawn red there too).
  const faultNote = h("div.fault-list", { role: "alert", hidden: true });
  const armList = h("ul.arm-list");
  const panelBox = h("div.panel-box");

  // The data set overlay (fig. 5.7).
  const dsSelect = h("select", { name: "dataset", "aria-label": "data set" }, h("option", { value: "", text: "data set…" }));
  const demoInput = h("input", { name: "demonstration", type: "text", inputmode: "numeric", placeholder: "demonstration id", size: 12, "aria-label": "demonstration id (its events)" });
  const overlayNote = h("p.overlay-note.muted");
  const legend = h("div.legend");
  const overlayError = h("p.error", { hidden: true });

  root.append(h("section.cell-view", {},
    h("div.stage-column", {},
      h("div.toolbar", {}, h("span.muted", { text: "view" }), presetButtons, fps, rate),
      stage,
      collisionNote,
      h("div.overlay", {},
        h("div.overlay-controls", {}, h("strong", { text: "Data set " }), dsSelect, demoInput,
          h("button", { text: "Show", on: { click: () => showOverlay() } }),
          h("button", { text: "Clear", on: { click: () => clearOverlay() } })),
        overlayError, overlayNote, legend)),
    h("aside.arms-column", {}, h("h2", {}, `Cell ${geometry.cell} `, h("span.muted", { text: "arms" })), armList, panelBox)));

  const scene = new CellScene(stage, geometry);
  stage.append(faultNote);
  const panels = new Map(geometry.arms.map((a) => [a.name, armPanel(a)]));
  const listItems = new Map();
  let selected = query.get("arm") && panels.has(query.get("arm")) ? query.get("arm") : geometry.arms[0].name;
  for (const a of geometry.arms) {
    const item = h("li", { dataset: { arm: a.name }, tabindex: "0", role: "button",
      on: { click: () => select(a.name), keydown: (e) => { if (e.key === "Enter") select(a.name); } } },
      h("span.name", { text: a.name }), h("span.state", { text: "—" }), h("span.reason"));
    listItems.set(a.name, item);
    armList.append(item);
  }
  function select(name) {
    selected = name;
    for (const [n, item] of listItems) item.classList.toggle("selected", n === name);
    clear(panelBox, panels.get(name).el);
  }
  select(selected);

  function presetNote(name) {
    overlayError.hidden = false;
    overlayError.textContent = `no ${name} view: the cell has no camera arm with an instrument`;
  }

  // Exposed state: what is drawn, the frame rate.
  const stats = { fps: 0, frames: 0, states: 0, stateRate: 0 };
  const exposed = {
    stats,
    arms: {},
    highlighted: [],
    overlay: null,
    drawnOrigin: (arm, i) => scene.drawnOrigin(arm, i),
    partColour: (arm, part) => scene.arms.get(arm)?.colourOf.get(part) ?? null,
    preset: (name) => scene.preset(name),
    scene,
  };
  window.__aramisCell = exposed;

  // The thread from the simulated cell's world model (GET /api/device_sim/world), a few times a second: a rope's
  // particles, or a string's two ends (where the grippers hold them). A cell without the simulator (real
  // hardware) has no world (404): the geometry's thread stays drawn as it rests, and the page stops asking.
  exposed.thread = { model: null, points: 0, t: null };
  let threadTimer = null;
  let left = false; // the view was left: an answer still on its way draws nothing and asks no more
  async function pollThread() {
    try {
      const w = await get("/api/device_sim/world");
      if (left) return;
      const th = w.thread;
      if (th) {
        const points = th.points ?? [th.ends.anchor, th.ends.free];
        scene.setThread(points);
        Object.assign(exposed.thread, { model: th.model ?? "string", points: points.length, t: w.t, broken: !!th.broken });
      }
      threadTimer = setTimeout(pollThread, THREAD_POLL_MS);
    } catch (exc) {
      // no simulator in this system (404): stop asking; anything else (a restart, a busy machine): ask later
      threadTimer = left || exc?.status === 404 ? null : setTimeout(pollThread, THREAD_RETRY_MS);
    }
  }
  pollThread();
  exposed.drawnThread = () => scene.drawnThread();

  let dismissed = null;
  // The newest state waits for the next animation frame: however fast states come, each frame applies one
  // (the newest), so the page's work per second is bounded by its frame rate and drawing comes first.
  let pending = null;
  const off = watchGateway((g) => {
    stats.stateRate = g.rate;
    stats.states = g.count;
    pending = g;
  });
  // What each arm's panel and list entry last showed: an unchanged arm is not touched (most states at rest).
  const shownKey = new Map();
  function apply(g) {
    setText(rate, `${fmt(g.rate, 1)} states/s${g.connected ? "" : ` · ${g.reason}`}`);
    setClass(rate, g.connected ? "rate muted" : "rate dead");
    const m = g.message;
    if (!m?.arms) return;
    const hits = collisionParts(m);
    const hitKey = [...hits].sort().join(" ");
    const shown = hitKey && hitKey !== dismissed ? hits : new Set();
    const faults = [];
    for (const a of geometry.arms) {
      const s = armOf(m, a.name);
      if (!s) continue;
      if (s.state === "FAULT") faults.push(`${a.name}: ${s.fault}`);
      const key = [s.state, s.is_homed, s.is_busy, s.fault, s.source, s.last_rejection?.reason, s.measured_js,
        s.setpoint_js, s.instrument?.measured_js, s.measured_cp?.tip?.position, s.port?.distance, s.port?.inserted,
        [...shown].join(" ")].join("|");
      if (shownKey.get(a.name) === key) continue;
      shownKey.set(a.name, key);
      const model = scene.arms.get(a.name);
      model.update(s.measured_js, s.instrument?.measured_js ?? null);
      model.highlight(s.state === "FAULT", shown);
      exposed.arms[a.name] = {
        q: model.q, instrument: model.instrument, state: s.state, fault: s.fault,
      };
      panels.get(a.name).update(s);
      const item = listItems.get(a.name);
      if (item.dataset.state !== s.state) item.dataset.state = s.state;
      setClass(item.querySelector(".state"), `state ${STATE_CLASS[s.state] ?? "off"}`);
      setText(item.querySelector(".state"), `${s.state}${s.is_homed ? " · homed" : ""}`);
      setText(item.querySelector(".reason"), s.fault ?? "");
    }
    exposed.highlighted = [...shown];
    const faultText = faults.map((f) => `FAULT ${f}`).join("\n");
    if (faultNote.dataset.text !== faultText) {
      faultNote.dataset.text = faultText;
      faultNote.hidden = !faults.length;
      clear(faultNote, ...faults.map((f) => h("div", { text: `FAULT ${f}` })));
    }
    const key = shown.size ? hitKey : "";
    if (collisionNote.dataset.key !== key) {
      collisionNote.dataset.key = key;
      collisionNote.hidden = !key;
      clear(collisionNote, key ? [h("span", { text: `collision (newest refusal): ${[...shown].join(", ")} ` }),
        h("button", { text: "dismiss", on: { click: () => { dismissed = hitKey; } } })] : []);
    }
  }

  // Drawing: every animation frame; the frame rate over each second.
  let raf = 0;
  let t0 = performance.now();
  let n = 0;
  const draw = (now) => {
    if (pending) {
      apply(pending);
      pending = null;
    }
    scene.render();
    stats.frames += 1;
    n += 1;
    if (now - t0 >= 1000) {
      stats.fps = (n * 1000) / (now - t0);
      fps.textContent = `${fmt(stats.fps, 0)} frames/s`;
      stage.dataset.fps = stats.fps.toFixed(1);
      t0 = now;
      n = 0;
    }
    raf = requestAnimationFrame(draw);
  };
  raf = requestAnimationFrame(draw);

  // The data set overlay.
  async function fillDatasets() {
    try {
      const list = await datasets();
      for (const ds of list.data) {
        dsSelect.append(h("option", { value: String(ds.id), text: `${ds.id} · ${ds.name || ds.program || "unnamed"} (${ds.status})` }));
      }
      if (!list.data.length) overlayNote.textContent = "no recorded data sets yet";
    } catch (exc) {
      overlayNote.textContent = `data sets unavailable: ${exc.message}`;
    }
  }

  function clearOverlay() {
    scene.setOverlay([]);
    clear(legend);
    overlayNote.textContent = "";
    overlayError.hidden = true;
    exposed.overlay = null;
  }

  async function showOverlay() {
    overlayError.hidden = true;
    const id = dsSelect.value;
    if (!id) {
      overlayError.hidden = false;
      overlayError.textContent = "data set: choose one";
      dsSelect.setAttribute("aria-invalid", "true");
      return;
    }
    dsSelect.removeAttribute("aria-invalid");
    const demo = demoInput.value.trim();
    if (demo && !/^[1-9][0-9]*$/.test(demo)) {
      overlayError.hidden = false;
      overlayError.textContent = "demonstration id: a positive whole number, or empty";
      demoInput.setAttribute("aria-invalid", "true");
      return;
    }
    demoInput.removeAttribute("aria-invalid");
    overlayNote.textContent = "loading…";
    try {
      const traj = await loadTrajectories(id);
      let ev = null;
      let evProblem = null;
      if (demo) {
        try {
          ev = await loadEvents(demo, id);
        } catch (exc) {
          evProblem = exc.message;
        }
      }
      scene.setOverlay([...traj.objects, ...(ev ? ev.objects : [])]);
      clear(legend,
        ...traj.lines.map((l) => h("span.item", {}, h("span.swatch", { style: `background:${l.colour}` }), `${l.arm} tip (${l.points} of ${l.total} samples)`)),
        ...(ev ? [...new Set(ev.events.map((e) => e.kind))].map((k) => h("span.item", {}, h("span.dot", { style: `background:${EVENT_COLOURS[k] ?? "#455a64"}` }), k)) : []));
      const parts = [`data set ${traj.dataset.id}: ${traj.lines.length} tip trajectories`];
      if (!traj.lines.length) parts.push("(it has no measured_cp stream)");
      if (ev) parts.push(`${ev.events.length} events of demonstration ${ev.demonstration.id}`);
      else if (evProblem) parts.push(`no events: ${evProblem}`);
      else parts.push("no events shown: events come from a demonstration of this data set (Get primitives); give its id");
      overlayNote.textContent = parts.join(" · ");
      exposed.overlay = { lines: traj.lines, events: ev ? ev.events : [], note: overlayNote.textContent };
    } catch (exc) {
      overlayNote.textContent = "";
      overlayError.hidden = false;
      overlayError.textContent = `data set ${id}: ${exc.message}`;
    }
  }
  fillDatasets();

  return () => {
    cancelAnimationFrame(raf);
    off();
    scene.dispose();
    left = true;
    if (threadTimer) clearTimeout(threadTimer);
    if (window.__aramisCell === exposed) delete window.__aramisCell;
  };
}
