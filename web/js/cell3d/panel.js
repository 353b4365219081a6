// One arm's panel (thesis 3.4.1, the online control dialog's per-robot part): the CRTK state and its reason,
// enable / disable / home / reset / stop, a slider and jog buttons per joint (move_jp), the jaw, the tip
// position (measured_cp) and the port constraint. Every refusal is shown with the gateway's reason, in the
// panel (where the person looks) and as a toast.
//
// Nothing is sent while a slider is dragged: a move_jp goes out when it is let go (change), or on a jog
// button, with the measured joints and only that joint changed. move_jp moves from rest (409 otherwise).
import { h, fmt } from "../dom.js";
import { toast } from "../toast.js";
import { command, jaw as jawCommand, moveJp } from "./gateway.js";

const DEG = 180 / Math.PI;

// Setters that leave the DOM alone when nothing changed: a state message arrives 20 times a second, and
// every text or class written, even the same one, makes the browser lay out and paint the panel again
// (on a machine without a GPU that costs the 3-D view its frames).
export function setText(el, text) {
  if (el.textContent !== text) el.textContent = text;
}

export function setClass(el, cls) {
  if (el.className !== cls) el.className = cls;
}

function setHidden(el, hidden) {
  if (el.hidden !== hidden) el.hidden = hidden;
}

function setValue(input, value) {
  if (Math.abs(Number(input.value) - value) > 1e-6) input.value = String(value);
}

function stateClass(s) {
  return { ENABLED: "ok", DISABLED: "off", PAUSED: "warn", FAULT: "fault" }[s] ?? "off";
}

/**
 * ``arm``: the arm's entry of GET /api/cell/geometry; returns {el, update(status)} where status is the
 * gateway's ArmStatus (a state message's arms[i], or a command's answer).
 */
export function armPanel(arm) {
  const name = arm.name;
  const state = h("span.state", { text: "—" });
  const flags = h("span.flags.muted");
  const fault = h("p.fault-text", { role: "alert", hidden: true });
  const refusal = h("p.refusal", { hidden: true, role: "status" });
  const rejection = h("p.rejection.muted", { hidden: true });
  let status = null;

  function showRefusal(what, exc) {
    const text = `${what} refused (${exc.status || "no answer"}): ${exc.message}${exc.field ? ` [${exc.field}]` : ""}`;
    refusal.textContent = text;
    refusal.hidden = false;
    toast(`${name}: ${text}`);
  }

  async function send(what, fn) {
    refusal.hidden = true;
    try {
      const answer = await fn();
      if (answer && answer.arm === name) update(answer);
      return answer;
    } catch (exc) {
      showRefusal(what, exc);
      return null;
    }
  }

  const buttons = {
    enable: h("button.primary", { text: "Enable", on: { click: () => send("enable", () => command(name, "enable")) } }),
    disable: h("button", { text: "Disable", on: { click: () => send("disable", () => command(name, "disable")) } }),
    home: h("button", { text: "Home", on: { click: () => send("home", () => command(name, "home")) } }),
    reset: h("button", { text: "Reset", on: { click: () => send("reset", () => command(name, "reset")) } }),
    stop: h("button.danger", { text: "Stop", title: "controlled stop, then hold (CRTK hold)", on: { click: () => send("stop", () => command(name, "hold")) } }),
  };
  for (const [k, b] of Object.entries(buttons)) b.dataset.command = k;

  const step = h("input.step", { type: "number", value: "1", min: "0.01", max: "30", step: "0.1", "aria-label": "jog step, deg", name: "jog-step" });
  const stepError = h("span.error.small", { hidden: true });

  function jogStep() {
    const v = Number(step.value);
    if (!Number.isFinite(v) || v <= 0 || v > 30) {
      stepError.textContent = "jog step: a number of degrees in (0, 30]";
      stepError.hidden = false;
      step.setAttribute("aria-invalid", "true");
      return null;
    }
    stepError.hidden = true;
    step.removeAttribute("aria-invalid");
    return v / DEG;
  }

  function moveJoint(i, value, what) {
    if (!status) return;
    const target = status.measured_js.slice(0, 6);
    target[i] = value;
    // What went out last, for a person reading the page's source and for tests.
    el.dataset.sent = JSON.stringify({ what, position: target });
    send(what, () => moveJp(name, target));
  }

  const joints = arm.joint_limits.map(([lo, hi], i) => {
    const slider = h("input", {
      type: "range", min: String(lo * DEG), max: String(hi * DEG), step: "0.1", value: "0",
      "aria-label": `${name} J${i + 1}, deg`, dataset: { joint: String(i) },
    });
    const measured = h("td.num.measured");
    const target = h("td.num.target.muted");
    let dragging = false;
    slider.addEventListener("input", () => { dragging = true; target.textContent = fmt(Number(slider.value), 1); });
    slider.addEventListener("change", () => {
      dragging = false;
      moveJoint(i, Number(slider.value) / DEG, `move_jp J${i + 1}`);
    });
    const jog = (sign) => h("button.jog", {
      text: sign > 0 ? "+" : "−", "aria-label": `${name} J${i + 1} ${sign > 0 ? "+" : "-"}`,
      on: { click: () => {
        const s = jogStep();
        if (s !== null && status) moveJoint(i, status.measured_js[i] + sign * s, `jog J${i + 1}`);
      } },
    });
    const row = h("tr", { dataset: { joint: String(i) } },
      h("th", { text: `J${i + 1}` }), measured,
      h("td.slider", {}, h("span.limit.muted", { text: fmt(lo * DEG, 0) }), slider, h("span.limit.muted", { text: fmt(hi * DEG, 0) })),
      h("td.jog", {}, jog(-1), jog(+1)), target);
    return { row, slider, measured, target, isDragging: () => dragging };
  });

  let jawRow = null;
  if (arm.instrument && arm.instrument.jaw_limits[1] > arm.instrument.jaw_limits[0]) {
    const [lo, hi] = arm.instrument.jaw_limits;
    const slider = h("input", { type: "range", min: String(lo * DEG), max: String(hi * DEG), step: "0.5", value: "0", "aria-label": `${name} jaw, deg` });
    const measured = h("td.num.measured");
    slider.addEventListener("change", () => send("jaw", () => jawCommand(name, Number(slider.value) / DEG)));
    jawRow = { slider, measured, row: h("tr.jaw", {}, h("th", { text: "jaw" }), measured, h("td.slider", {}, h("span.limit.muted", { text: fmt(lo * DEG, 0) }), slider, h("span.limit.muted", { text: fmt(hi * DEG, 0) })), h("td"), h("td")) };
  }

  const tip = h("td.num.tip", { colspan: 4 });
  const port = h("td.port", { colspan: 4 });

  const el = h("section.arm-panel", { dataset: { arm: name } },
    h("div.head", {}, h("h3", { text: name }), state, flags, h("span.muted.model", { text: `${arm.model} · ${arm.role}${arm.instrument ? ` · ${arm.instrument.kind}` : ""}` })),
    // The commands first and always in the same place: a fault or refusal appearing never moves a button.
    h("div.commands", {}, Object.values(buttons)),
    fault,
    refusal,
    rejection,
    h("table.joints", {},
      h("thead", {}, h("tr", {}, h("th", { text: "" }), h("th", { text: "measured °" }), h("th", { text: "move_jp target (limits °)" }), h("th", {}, "jog ", step), h("th", { text: "set °" }))),
      h("tbody", {}, joints.map((j) => j.row), jawRow ? jawRow.row : null)),
    stepError,
    h("table.cartesian", {},
      h("tbody", {},
        h("tr", {}, h("th", { text: "tip (mm, frame 0)" }), tip),
        arm.instrument ? h("tr", {}, h("th", { text: "port" }), port) : null)),
  );

  function update(s) {
    status = s;
    if (el.dataset.state !== s.state) el.dataset.state = s.state;
    setText(state, s.state);
    setClass(state, `state ${stateClass(s.state)}`);
    setText(flags, [s.is_homed ? "homed" : "not homed", s.is_busy ? "busy" : null, `source ${s.source}`].filter(Boolean).join(" · "));
    setHidden(fault, !s.fault);
    setText(fault, s.fault ? `FAULT: ${s.fault}` : "");
    const r = s.last_rejection;
    setHidden(rejection, !r);
    setText(rejection, r ? `newest refusal (${r.code}): ${r.reason}` : "");
    joints.forEach((j, i) => {
      const v = s.measured_js[i] * DEG;
      setText(j.measured, fmt(v, 2));
      if (!j.isDragging()) {
        // The slider rests on the measured joint; rounded to its step so that noise does not repaint it.
        setValue(j.slider, Math.round(v * 10) / 10);
        const sp = s.setpoint_js?.[i];
        setText(j.target, sp === undefined ? "—" : fmt(sp * DEG, 1));
      }
    });
    if (jawRow && s.instrument) {
      const v = s.instrument.measured_js[3] * DEG;
      setText(jawRow.measured, fmt(v, 1));
      if (document.activeElement !== jawRow.slider) setValue(jawRow.slider, Math.round(v * 2) / 2);
    }
    const p = s.measured_cp?.tip?.position;
    setText(tip, p ? p.map((v) => fmt(v * 1000, 1)).join("  ") : "—");
    if (s.port) {
      setText(port, `${s.port.port}: ${s.port.inserted ? "inserted" : "not inserted"}, axis ${fmt(s.port.distance * 1000, 2)} mm from the port (tolerance ${fmt(s.port.tolerance * 1000, 1)} mm), depth ${fmt(s.port.depth * 1000, 1)} mm`);
    }
    const enabled = s.state === "ENABLED";
    const disabled = {
      enable: s.state !== "DISABLED",
      disable: s.state === "DISABLED",
      home: !enabled || s.is_homed,
      reset: enabled,
      stop: !enabled && s.state !== "PAUSED",
    };
    for (const [k, b] of Object.entries(buttons)) if (b.disabled !== disabled[k]) b.disabled = disabled[k];
    const still = !enabled || !s.is_homed;
    for (const j of joints) if (j.slider.disabled !== still) j.slider.disabled = still;
    if (jawRow && jawRow.slider.disabled !== !enabled) jawRow.slider.disabled = !enabled;
  }

  return { el, update };
}
