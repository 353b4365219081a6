// Online control: the thesis' online GUI (3.4.1, fig. 3.19) on the gateway's online control API
// (services/robot_gateway/online.py): a program (which arms start), the options, Start / Stop, and the
// "Current Activity" box that annotates the running recording.
//
// Options the gateway has are live (collision detection is its whole-cell switch, PUT /collision; Write Data
// and the data set's name go with the start). Options it lacks per start are shown disabled with the reason,
// never pretended: "Simulation only" is chosen when the gateway starts, forces are always measured where an
// arm has a sensor, and force feedback needs the masters (the haptics service is empty).
//
// What runs is shown per arm from the gateway's own state (/ws/robot_gateway/state carries online.arm_states),
// so an arm that faulted while online control runs is shown in red with its fault, not as "running".
import { get, socket } from "../api.js";
import { h, clear, ensureStyle } from "../dom.js";
import { toast } from "../toast.js";
import * as api from "../online/api.js";
import { ACTIVITIES, labelOf } from "../online/activities.js";

export const title = "Online control";

/** Programs as the thesis' combo box offers them: named sets of arms, made from the cell's ports. */
function programs(cell) {
  const at = (port) => cell.arms.find((a) => a.port === port)?.name;
  const out = [];
  const two = [at("right"), at("left")].filter(Boolean);
  if (two.length === 2) out.push({ name: "2 arms: manual", arms: two });
  const three = [...two, at("assistant")].filter(Boolean);
  if (three.length === 3) out.push({ name: "3 arms: manual with assistant", arms: three });
  for (const a of cell.arms) out.push({ name: `${a.name} alone`, arms: [a.name] });
  out.push({ name: "all arms", arms: cell.arms.map((a) => a.name) });
  return out;
}

function option(label, input, note) {
  return h("label.option", {}, input, h("span", {}, label), note ? h("small.note", { text: note }) : null);
}

export async function mount(root) {
  ensureStyle("css/online.css");
  const [cell, armList] = await Promise.all([get("/api/cell"), api.arms()]);
  const progs = programs(cell);

  // --- the form ---------------------------------------------------------------------------------------------
  const program = h("select", { id: "online-program", name: "program" },
    progs.map((p, i) => h("option", { value: String(i), text: p.name })));
  const armBoxes = Object.fromEntries(cell.arms.map((a) => [a.name,
    h("input", { type: "checkbox", name: "arm", value: a.name, dataset: { arm: a.name } })]));
  const pickProgram = () => {
    const p = progs[Number(program.value)];
    for (const [name, box] of Object.entries(armBoxes)) box.checked = p.arms.includes(name);
  };
  program.addEventListener("change", pickProgram);
  const simulation = h("input", { type: "checkbox", id: "opt-simulation", disabled: true });
  const collision = h("input", { type: "checkbox", id: "opt-collision" });
  const sensors = armList.filter((a) => a.instrument?.force_sensor).map((a) => a.arm);
  const forces = h("input", { type: "checkbox", id: "opt-forces", disabled: true, checked: sensors.length > 0 });
  const feedback = h("input", { type: "checkbox", id: "opt-feedback", disabled: true });
  const writeData = h("input", { type: "checkbox", id: "opt-write-data", name: "write_data" });
  const dataset = h("input", { id: "online-dataset", name: "dataset", placeholder: "name of the new data set",
    maxlength: 200, autocomplete: "off" });
  const operator = h("input", { id: "online-operator", name: "operator", maxlength: 200 });
  const notes = h("textarea", { id: "online-notes", name: "notes", rows: 2 });
  const formError = h("p.error.form-error", { id: "online-error", role: "alert" });
  const startBtn = h("button.primary", { id: "online-start", type: "submit", text: "Start" });
  const stopBtn = h("button.danger", { id: "online-stop", type: "button", text: "Stop", disabled: true });
  const busy = h("span.busy.muted", { id: "online-busy" });
  const fieldInputs = { program, arms: armBoxes[cell.arms[0]?.name], dataset, write_data: writeData, operator, notes };

  const form = h("form.online-form", { id: "online-form", novalidate: true },
    h("h2", { text: "Program" }),
    h("div.row", {}, h("label", { for: "online-program", text: "Program" }), program),
    h("fieldset.arms", {}, h("legend", { text: "Arms the program starts" }),
      cell.arms.map((a) => h("label.arm", {}, armBoxes[a.name], ` ${a.name}`, h("small.muted", { text: ` ${a.role}` })))),
    h("h2", { text: "Options" }),
    option("Simulation only", simulation,
      "set when the gateway starts (ARAMIS_ROBOT_GATEWAY_SIMULATION_ONLY), not per program"),
    option("Collision detection", collision, "the gateway's whole-cell check of every setpoint; applies at once"),
    option("Measure forces", forces, sensors.length
      ? `always on: the gateway reads the force amplifiers of ${sensors.join(", ")}`
      : "no arm of this cell has a force sensor"),
    option("Force feedback", feedback, "needs the haptic masters: the haptics service does not drive them yet"),
    option("Write data", writeData, "record everything into a new data set"),
    h("div.row", {}, h("label", { for: "online-dataset", text: "Data set" }), dataset),
    h("div.row", {}, h("label", { for: "online-operator", text: "Operator" }), operator),
    h("div.row", {}, h("label", { for: "online-notes", text: "Notes" }), notes),
    formError,
    h("div.actions", {}, startBtn, stopBtn, busy),
  );

  // --- what runs ----------------------------------------------------------------------------------------------
  const summary = h("p.summary", { id: "online-summary", text: "…" });
  const armRows = h("tbody");
  const recordingBox = h("p.recording.muted", { id: "online-recording", text: "no recording" });
  const failure = h("div.failure", { id: "online-failure", hidden: true });
  const activity = h("select", { id: "activity-code" },
    ACTIVITIES.map((a) => h("option", { value: String(a.code), text: `${a.code} · ${a.label}` })));
  const activityLabel = h("input", { id: "activity-label", placeholder: "label (default: the choice's)", maxlength: 200 });
  const activityBtn = h("button", { id: "activity-set", type: "button", text: "Set activity", disabled: true });
  const activityLog = h("ol.activity-log", { id: "activity-log" });
  const current = h("span.current-activity", { id: "activity-current", text: "—" });

  root.append(h("div.online", {},
    form,
    h("section.running", {},
      h("h2", { text: "Online control" }),
      summary,
      failure,
      h("table.online-arms", { id: "online-arms" },
        h("thead", {}, h("tr", {}, ["arm", "state", "homed", "source", "fault"].map((t) => h("th", { text: t })))),
        armRows),
      h("h2", { text: "Recording" }),
      recordingBox,
      h("h2", {}, "Current activity ", current),
      h("div.activity", {}, activity, activityLabel, activityBtn),
      activityLog)));

  // --- state --------------------------------------------------------------------------------------------------
  let state = await api.online();
  let gateway = null;
  let failedArms = {};
  let timer = null;

  const setBusy = (what) => {
    clearInterval(timer);
    if (!what) {
      busy.textContent = "";
      return;
    }
    const t0 = performance.now();
    const tick = () => { busy.textContent = `${what}… ${((performance.now() - t0) / 1000).toFixed(1)} s`; };
    tick();
    timer = setInterval(tick, 100);
  };

  let drawn = "";
  const render = () => {
    // Pushed 20 times a second: redraw only what changed (a link being replaced under the pointer loses its click).
    const live = Object.fromEntries((gateway?.arms || []).map((a) => [a.arm, a]));
    const signature = JSON.stringify([state, failedArms, busy.textContent === "",
      Object.values(live).map((a) => [a.arm, a.state, a.source, a.fault, a.is_homed])]);
    if (signature === drawn) return;
    drawn = signature;
    const running = state.running;
    startBtn.disabled = running || busy.textContent !== "";
    stopBtn.disabled = !running || busy.textContent !== "";
    activityBtn.disabled = !(running && state.recording);
    for (const el of [program, writeData, dataset, operator, notes, ...Object.values(armBoxes)]) el.disabled = running;
    if (running) {
      const since = new Date(state.started * 1000).toLocaleTimeString();
      summary.className = `summary ${state.ok ? "ok" : "fault"}`;
      summary.textContent = state.ok
        ? `running: ${state.program || "(no program name)"} since ${since}`
        : `an arm of ${state.program || "the program"} is in FAULT: online control no longer drives it`;
    } else {
      summary.className = "summary idle";
      summary.textContent = "not running";
    }
    const names = running ? state.arms : Object.keys(failedArms);
    clear(armRows, ...names.map((name) => {
      const s = state.arm_states?.[name] || live[name] || {};
      const fault = s.fault || failedArms[name] || "";
      const bad = s.state === "FAULT" || Boolean(failedArms[name]);
      return h("tr", { dataset: { arm: name }, class: bad ? "bad" : "" },
        h("td", { text: name }),
        h("td", { class: `state ${s.state || ""}`, text: s.state || "—" }),
        h("td", { text: s.is_homed ? "yes" : "no" }),
        h("td", { text: live[name]?.source || "—" }),
        h("td.fault", { text: fault }));
    }));
    const rec = state.recording;
    if (rec && rec.dataset_id != null) {
      recordingBox.className = "recording";
      recordingBox.textContent = "";
      recordingBox.append(
        running ? "writing " : "wrote ",
        h("a", { href: `#/recordings/${rec.dataset_id}`, text: `${rec.name} (#${rec.dataset_id})` }),
        ` · ${rec.samples} samples`);
    } else {
      recordingBox.className = "recording muted";
      recordingBox.textContent = running ? "not writing data" : "no recording";
    }
  };

  const showFailure = (exc) => {
    failedArms = exc.body?.details?.arms || {};
    failure.hidden = false;
    clear(failure,
      h("strong", { text: "online control did not start" }),
      h("p", { text: exc.message }),
      Object.keys(failedArms).length
        ? h("ul", {}, Object.entries(failedArms).map(([arm, why]) => h("li", { dataset: { arm } },
          h("b", { text: arm }), `: ${why.startsWith(`${arm}: `) ? why.slice(arm.length + 2) : why}`)))
        : null);
  };

  const showFieldError = (exc) => {
    formError.textContent = exc.field ? `${exc.field}: ${exc.message}` : exc.message;
    for (const el of form.querySelectorAll(".invalid")) el.classList.remove("invalid");
    const el = fieldInputs[exc.field];
    if (el) el.classList.add("invalid");
  };

  form.addEventListener("submit", async (event) => {
    event.preventDefault();
    formError.textContent = "";
    for (const el of form.querySelectorAll(".invalid")) el.classList.remove("invalid");
    failure.hidden = true;
    failedArms = {};
    const chosen = Object.entries(armBoxes).filter(([, b]) => b.checked).map(([n]) => n);
    if (!chosen.length) {
      showFieldError({ field: "arms", message: "choose at least one arm" });
      return;
    }
    if (writeData.checked && !dataset.value.trim()) {
      showFieldError({ field: "dataset", message: "Write data needs the name of the new data set" });
      dataset.focus();
      return;
    }
    const body = {
      program: progs[Number(program.value)].name,
      arms: chosen,
      write_data: writeData.checked,
      dataset: writeData.checked ? dataset.value.trim() : null,
      operator: operator.value,
      notes: notes.value,
    };
    setBusy("starting: enabling and homing the arms");
    render();
    try {
      state = await api.start(body);
      clear(activityLog);
      current.textContent = "—";
    } catch (exc) {
      if (exc.status === 503 || exc.body?.details?.arms) showFailure(exc);
      else showFieldError(exc);
    } finally {
      setBusy(null);
      render();
    }
  });

  stopBtn.addEventListener("click", async () => {
    setBusy("stopping: holding the arms, storing the recording");
    render();
    try {
      state = await api.stop();
      toast(state.recording ? `stopped; data set ${state.recording.name} holds ${state.recording.samples} samples`
        : "online control stopped", "info");
    } catch (exc) {
      toast(`stop: ${exc.message}`);
    } finally {
      setBusy(null);
      render();
    }
  });

  collision.addEventListener("change", async () => {
    const want = collision.checked;
    try {
      collision.checked = (await api.setCollision(want)).enabled;
    } catch (exc) {
      collision.checked = !want;
      toast(`collision detection: ${exc.message}`);
    }
  });

  const chooseActivity = () => { activityLabel.placeholder = labelOf(Number(activity.value)); };
  activity.addEventListener("change", chooseActivity);
  chooseActivity();
  activityBtn.addEventListener("click", async () => {
    const code = Number(activity.value);
    const label = activityLabel.value.trim() || labelOf(code);
    try {
      const row = await api.activity(code, label);
      current.textContent = `${row.code} · ${row.label}`;
      activityLog.prepend(h("li", { dataset: { code: String(row.code) } },
        h("time", { text: `${((row.t - state.started)).toFixed(1)} s` }), ` ${row.code} · ${row.label}`));
      activityLabel.value = "";
    } catch (exc) {
      toast(`current activity: ${exc.message}${exc.field ? ` (field ${exc.field})` : ""}`);
    }
  });

  collision.checked = (await api.collision()).enabled;
  if (state.running) {
    const i = progs.findIndex((p) => p.name === state.program);
    if (i >= 0) program.value = String(i);
    for (const [name, box] of Object.entries(armBoxes)) box.checked = state.arms.includes(name);
  } else {
    pickProgram();
  }
  render();

  // The recorder's sample count while it writes; the gateway's state (online control, every arm) pushed.
  const poll = setInterval(async () => {
    if (!state.running || !state.recording) return;
    try {
      const rec = await api.recording();
      if (rec.recording && rec.dataset_id === state.recording.dataset_id) state.recording = { ...state.recording, samples: rec.samples };
    } catch { /* shown by the next answer */ }
  }, 1000);
  const close = socket("/ws/robot_gateway/state", (msg) => {
    gateway = msg;
    if (typeof msg.collision === "boolean" && document.activeElement !== collision) collision.checked = msg.collision;
    // A start or stop in flight answers itself; the push must not undo what its answer will say.
    if (busy.textContent === "" && msg.online) {
      const recording = state.recording && msg.online.recording?.dataset_id === state.recording.dataset_id
        ? state.recording : msg.online.recording;
      state = { ...msg.online, recording };
    }
    render();
  });
  return () => {
    close();
    clearInterval(poll);
    clearInterval(timer);
  };
}
