// The key-frame editor (thesis 3.4.4: key-framing, key-frames met at exact times, the speed check; 3.4.1: offline
// first, nothing moves until the user acknowledges): stored trajectories, one track of key-frames per arm, a
// time axis whose markers a drag re-times, the plan's preview in the 3-D cell, and the execution of a checked
// trajectory through the planner (services/planner).
//
// Routes: #/keyframes (the list and a new trajectory), #/keyframes/<id> (a stored one).
//
// Choices, and why:
// * **A stored trajectory is edited in the store.** Each edit of a stored trajectory (a field, a drag, a taught
//   posture, a deleted key-frame) is sent at once (PATCH of the key-frame, POST of an inserted one, PUT of the
//   whole for the rest), and the page shows what the planner answers: the service validates every edit, and a
//   refusal is shown on the field it names. A new trajectory, or a stored one with a track of fewer than two
//   key-frames (the store keeps none such), is a draft in the page until "Save".
// * **Plans are of what the page shows**, drafts included (POST /api/plan takes a definition); execution is of
//   the stored trajectory only (the planner checks it again from where the arms stand).
// * **Teach-in** asks the planner for the arm's current posture as a key-frame (GET /api/arms/<arm>/posture, in
//   the track's space) and inserts it like any key-frame: the same route for a draft and a stored trajectory.
//
// What the page shows is exposed for tests as window.__aramisKeyframes: the trajectory, the plan, the preview's
// time and the joints it draws, the newest run.
import { get } from "../api.js";
import { h, clear, fmt, ensureStyle } from "../dom.js";
import { toast } from "../toast.js";
import * as api from "../keyframes/api.js";
import { drawAxis } from "../keyframes/axis.js";
import { STOP_FIELDS, TCB_FIELDS, applyNeededDuration, duration, insertSorted, jawOf, snap, summary } from "../keyframes/model.js";

export const title = "Key-frames";

const RUN_POLL_MS = 250;
const ENDED = new Set(["done", "stopped", "failed"]);
const FIELD_HELP = {
  time: "s from the start",
  tension: "TCB tension, -1..1",
  continuity: "TCB continuity, -1..1",
  bias: "TCB bias, -1..1",
  ease_in: "acceleration time ta, s (empty: a third of the segment)",
  ease_out: "deceleration time td, s (empty: a third of the segment)",
  steepness: "n of eq. 3.8, 0..50",
  jaw: "jaw opening, rad",
};

const emptyTrajectory = () => ({ id: null, name: "", description: "", interpolation: "tcb", tracks: [] });
const copyOf = (value) => JSON.parse(JSON.stringify(value));

/** A field's text as the value sent: a number where it reads as one, else the text (the service says why not). */
function valueOf(text) {
  const s = text.trim();
  if (s === "") return null;
  const n = Number(s);
  return Number.isFinite(n) ? n : s;
}

class KeyframeEditor {
  constructor(root, geometry, modules) {
    this.root = root;
    this.geometry = geometry;
    this.traj = emptyTrajectory();
    this.draft = true;
    this.plan = null;
    this.planStale = false;
    this.fieldError = null; // {path, message}: shown on the input whose data-field is path
    this.run = null;
    this.runTimer = null;
    this.exposed = { traj: null, plan: null, preview: { time: null, index: null, arms: {} }, run: null, runSeen: [], plans: 0 };
    window.__aramisKeyframes = this.exposed;
    this.build(modules);
  }

  // -- the page ------------------------------------------------------------------------------------------------

  build(modules) {
    this.list = h("ul.kf-list");
    this.nameInput = h("input", { name: "name", type: "text", size: 28, placeholder: "name", "aria-label": "name",
      dataset: { field: "name" }, on: { change: () => this.setMeta({ name: this.nameInput.value.trim() }) } });
    this.descInput = h("textarea", { name: "description", rows: 2, cols: 48, placeholder: "description", "aria-label": "description",
      dataset: { field: "description" }, on: { change: () => this.setMeta({ description: this.descInput.value }) } });
    this.modeSelect = h("select", { name: "interpolation", "aria-label": "interpolation", dataset: { field: "interpolation" },
      on: { change: () => this.setMeta({ interpolation: this.modeSelect.value }) } },
    h("option", { value: "tcb", text: "tcb: through every key-frame (Hermite / TCB)" }),
    h("option", { value: "stop", text: "stop: at rest at each key-frame (eq. 3.8)" }));
    this.saveButton = h("button.primary", { text: "Save", dataset: { action: "save" }, on: { click: () => this.save() } });
    this.stateNote = h("span.kf-state.muted");
    this.tracksBox = h("div.kf-tracks");
    this.armSelect = h("select", { name: "new-arm", "aria-label": "arm of a new track" });
    this.spaceSelect = h("select", { name: "new-space", "aria-label": "space of a new track" },
      h("option", { value: "pose", text: "pose (the tip through the port)" }), h("option", { value: "joint", text: "joint" }));
    this.axisBox = h("div.kf-axis-box");
    this.violationList = h("ul.kf-violations");
    this.planNote = h("p.kf-plan-note", { role: "status" });
    this.peaks = h("div.kf-peaks");
    this.stage = h("div.kf-stage", { "aria-label": "3-D preview" });
    this.slider = h("input.kf-scrub", { type: "range", min: 0, max: 0, step: 1, value: 0, "aria-label": "preview time",
      disabled: true, on: { input: () => this.preview?.show(Number(this.slider.value)) } });
    this.playButton = h("button", { text: "Play", dataset: { action: "play" }, disabled: true, on: { click: () => this.togglePlay() } });
    this.timeLabel = h("span.kf-time-label.muted", { text: "— s" });
    this.recordBox = h("input", { type: "checkbox", name: "record", "aria-label": "record as a data set" });
    this.datasetInput = h("input", { type: "text", name: "dataset_name", size: 20, placeholder: "data set name", "aria-label": "data set name" });
    this.progress = h("progress.kf-progress", { max: 1, value: 0 });
    this.runNote = h("p.kf-run-note", { role: "status" });
    this.runButtons = Object.fromEntries(["pause", "resume", "abort"].map((c) =>
      [c, h(`button${c === "abort" ? ".danger" : ""}`, { text: c[0].toUpperCase() + c.slice(1), dataset: { action: c }, disabled: true,
        on: { click: () => this.command(c) } })]));
    this.tracking = h("div.kf-tracking");
    this.runsBox = h("div.kf-runs");

    this.root.append(h("section.kf-view", {},
      h("aside.kf-side", {},
        h("h2", { text: "Trajectories" }),
        h("button", { text: "New", dataset: { action: "new" }, on: { click: () => { location.hash = "#/keyframes"; } } }),
        this.list),
      h("div.kf-main", {},
        h("div.kf-head", {}, this.nameInput, this.modeSelect, this.saveButton, this.stateNote),
        this.descInput,
        this.tracksBox,
        h("div.kf-add-track", {}, h("span.muted", { text: "track of " }), this.armSelect, this.spaceSelect,
          h("button", { text: "Add track", dataset: { action: "add-track" }, on: { click: () => this.addTrack() } })),
        h("h3", { text: "Time axis" }),
        this.axisBox,
        h("div.kf-plan", {},
          h("div.kf-plan-bar", {}, h("button.primary", { text: "Plan", dataset: { action: "plan" }, on: { click: () => this.runPlan() } }), this.planNote),
          this.violationList, this.peaks),
        h("div.kf-preview", {},
          this.stage,
          h("div.kf-player", {}, this.playButton, this.slider, this.timeLabel)),
        h("div.kf-execute", {},
          h("h3", { text: "Execute" }),
          h("div.kf-exec-bar", {},
            h("button", { text: "Move to start", dataset: { action: "approach" }, on: { click: () => this.approach() } }),
            h("label", {}, this.recordBox, " record"), this.datasetInput,
            h("button.primary", { text: "Execute", dataset: { action: "execute" }, on: { click: () => this.execute() } }),
            this.runButtons.pause, this.runButtons.resume, this.runButtons.abort),
          this.progress, this.runNote, this.tracking,
          h("h3", { text: "Runs" }), this.runsBox))));

    this.preview = new modules.Preview(this.stage, this.geometry, modules);
    this.preview.onChange((t, index) => {
      this.slider.value = String(index);
      this.timeLabel.textContent = `${fmt(t, 3)} s`;
      this.stage.dataset.time = String(t);
      this.exposed.preview = { time: t, index, arms: this.preview.drawn() };
      this.axis?.setCursor(t);
      this.playButton.textContent = this.preview.playing ? "Pause" : "Play";
    });
    this.standStill();
  }

  async standStill() {
    try {
      const arms = await get("/api/robot_gateway/arms");
      this.preview.standStill(arms.data);
    } catch (exc) {
      toast(`the arms' postures for the preview: ${exc.message}`);
    }
  }

  // -- loading and the list ------------------------------------------------------------------------------------

  async refreshList() {
    let list;
    try {
      list = await api.listTrajectories();
    } catch (exc) {
      toast(`trajectories: ${exc.message}`);
      return;
    }
    clear(this.list, ...list.data.map((t) => h("li", { dataset: { id: String(t.id) }, class: t.id === this.traj.id ? "current" : "" },
      h("a", { href: `#/keyframes/${t.id}`, text: t.name }),
      h("span.muted", { text: ` ${t.arms.join(", ")} · ${t.keyframes} key-frames · ${fmt(t.duration, 2)} s` }),
      h("span.kf-list-actions", {},
        h("button", { text: "Copy", dataset: { action: "copy" }, on: { click: () => this.copy(t.id) } }),
        h("button.danger", { text: "Delete", dataset: { action: "delete" }, on: { click: () => this.remove(t.id, t.name) } })))));
    if (!list.data.length) this.list.append(h("li.muted", { text: "none stored yet" }));
  }

  async open(id) {
    try {
      this.show(await api.getTrajectory(id), false);
    } catch (exc) {
      toast(`trajectory ${id}: ${exc.message}`);
      return;
    }
    this.refreshRuns();
  }

  /** Shows ``traj``; ``draft``: whether it differs from the store (or is not stored). */
  show(traj, draft) {
    this.traj = traj;
    this.draft = draft;
    this.exposed.traj = copyOf(traj);
    if (this.plan) this.planStale = true;
    this.planNote.classList.toggle("stale", this.planStale);
    this.render();
  }

  render() {
    const t = this.traj;
    if (document.activeElement !== this.nameInput) this.nameInput.value = t.name;
    if (document.activeElement !== this.descInput) this.descInput.value = t.description ?? "";
    this.modeSelect.value = t.interpolation;
    this.stateNote.textContent = t.id == null ? "new: not stored yet" : this.draft ? `trajectory ${t.id}: unsaved changes` : `trajectory ${t.id}: stored`;
    this.stateNote.dataset.state = t.id == null ? "new" : this.draft ? "draft" : "stored";
    const used = new Set(t.tracks.map((k) => k.arm));
    clear(this.armSelect, ...this.geometry.arms.filter((a) => !used.has(a.name)).map((a) => h("option", { value: a.name, text: a.name })));
    clear(this.tracksBox, ...t.tracks.map((track, ti) => this.trackTable(track, ti)));
    if (!t.tracks.length) this.tracksBox.append(h("p.muted", { text: "no tracks: add one per arm, then its key-frames" }));
    this.axis = drawAxis(this.axisBox, t, {
      violations: this.plan?.violations ?? [],
      onRetime: (arm, index, time) => this.edit(arm, index, { time }),
      cursor: this.preview?.time() ?? null,
    });
    this.markFieldError();
    for (const li of this.list.querySelectorAll("li[data-id]")) li.classList.toggle("current", Number(li.dataset.id) === t.id);
  }

  trackTable(track, ti) {
    const tcb = this.traj.interpolation === "tcb";
    const params = tcb ? TCB_FIELDS : STOP_FIELDS;
    const rows = track.keyframes.map((kf, ki) => {
      const s = summary(kf);
      const input = (name, value) => h("td", {}, h("input.kf-field", {
        type: "text", inputmode: "decimal", size: 6, name, value: value == null ? "" : String(value), title: FIELD_HELP[name],
        "aria-label": `${track.arm} key-frame ${ki} ${name}`, dataset: { field: `tracks.${ti}.keyframes.${ki}.${name}` },
        on: { change: (e) => this.edit(track.arm, ki, { [name]: valueOf(e.target.value) }) } }));
      return h("tr", { dataset: { arm: track.arm, index: String(ki) } },
        input("time", kf.time),
        h("td.kind", { text: s.kind }),
        h("td.where", { text: s.text }),
        kf.pose ? input("jaw", kf.jaw) : h("td.muted", { text: fmt(jawOf(kf), 3) }),
        params.map((p) => input(p, kf[p])),
        h("td", {}, h("button", { text: "Delete", dataset: { action: "delete-keyframe" }, on: { click: () => this.deleteKeyframe(track.arm, ki) } })));
    });
    const teachTime = h("input", { type: "text", inputmode: "decimal", size: 6, name: "teach-time", placeholder: "end + 1 s",
      "aria-label": `${track.arm} teach-in time` });
    return h("div.kf-track", { dataset: { arm: track.arm } },
      h("div.kf-track-head", {},
        h("h3", {}, track.arm, h("span.muted", { text: ` · ${track.space} · ${track.keyframes.length} key-frames` })),
        h("span.kf-teach", {}, teachTime,
          h("button", { text: "Add current posture", dataset: { action: "teach" }, on: { click: () => this.teach(track.arm, teachTime.value) } })),
        h("button", { text: "Remove track", dataset: { action: "remove-track" }, on: { click: () => this.removeTrack(track.arm) } })),
      h("table.kf-table", {},
        h("thead", {}, h("tr", {}, ["time s", "kind", "where", "jaw rad", ...params, ""].map((c) => h("th", { text: c })))),
        h("tbody", {}, rows)));
  }

  // -- field errors --------------------------------------------------------------------------------------------

  /** The service's refusal: a toast, and on the input whose path it names (``prefix`` + a PATCH's own field). */
  refused(exc, what, prefix = "") {
    toast(`${what}: ${exc.message}`);
    if (exc.field) {
      this.fieldError = { path: `${prefix}${exc.field}`, message: exc.message };
      this.markFieldError();
    }
  }

  markFieldError() {
    for (const el of this.root.querySelectorAll("[aria-invalid]")) el.removeAttribute("aria-invalid");
    for (const el of this.root.querySelectorAll(".field-error")) el.remove();
    const fe = this.fieldError;
    if (!fe) return;
    // The field itself, or the nearest one its path lies in (a key-frame's "tracks.0.keyframes.1" names the row).
    let el = null;
    for (let path = fe.path; path && !el; path = path.includes(".") ? path.slice(0, path.lastIndexOf(".")) : "") {
      el = this.root.querySelector(`[data-field="${CSS.escape(path)}"]`)
        ?? this.root.querySelector(`[data-field^="${CSS.escape(`${path}.`)}"]`);
    }
    if (!el) return;
    el.setAttribute("aria-invalid", "true");
    el.insertAdjacentElement("afterend", h("span.field-error", { role: "alert", dataset: { errorFor: fe.path }, text: fe.message }));
  }

  // -- edits ---------------------------------------------------------------------------------------------------

  /** Whether edits go to the store at once: a stored trajectory without unsaved changes. */
  get live() {
    return this.traj.id != null && !this.draft;
  }

  trackIndex(arm) {
    return this.traj.tracks.findIndex((t) => t.arm === arm);
  }

  /** A changed copy of the trajectory: stored with PUT when live and every track has two key-frames, else a draft. */
  async change(fn, what) {
    const next = copyOf(this.traj);
    fn(next);
    if (this.live && next.tracks.every((t) => t.keyframes.length >= 2) && next.tracks.length) {
      try {
        this.fieldError = null;
        this.show(await api.replaceTrajectory(next.id, api.bodyOf(next)), false);
        return true;
      } catch (exc) {
        this.refused(exc, what);
        return false;
      }
    }
    this.fieldError = null;
    this.show(next, true);
    return true;
  }

  async setMeta(changes) {
    await this.change((t) => Object.assign(t, changes), "trajectory");
  }

  /** One key-frame's fields (``time``, TCB, sigmoid, jaw). */
  async edit(arm, index, changes) {
    const ti = this.trackIndex(arm);
    const prefix = `tracks.${ti}.keyframes.${index}.`;
    if (this.live) {
      const body = Object.fromEntries(Object.entries(changes).filter(([, v]) => v !== null));
      try {
        const out = await api.editKeyframe(this.traj.id, arm, index, body);
        this.fieldError = null;
        this.show(out, false);
      } catch (exc) {
        this.refused(exc, `${arm} key-frame ${index}`, exc.field && !exc.field.includes(".") ? prefix : "");
        this.render();
        // The refused text stays in its field, beside the service's reason, to be corrected.
        for (const [k, v] of Object.entries(changes)) {
          const el = this.root.querySelector(`[data-field="${CSS.escape(prefix + k)}"]`);
          if (el && v !== null) el.value = String(v);
        }
      }
      return;
    }
    await this.change((t) => {
      const kfs = t.tracks[ti].keyframes;
      for (const [k, v] of Object.entries(changes)) {
        if (v === null) delete kfs[index][k];
        else kfs[index][k] = v;
      }
      if ("time" in changes && typeof changes.time === "number") kfs.sort((a, b) => a.time - b.time);
    }, `${arm} key-frame ${index}`);
  }

  async deleteKeyframe(arm, index) {
    if (this.live) {
      try {
        this.show(await api.deleteKeyframe(this.traj.id, arm, index), false);
      } catch (exc) {
        this.refused(exc, `${arm} key-frame ${index}`, "");
      }
      return;
    }
    await this.change((t) => t.tracks[this.trackIndex(arm)].keyframes.splice(index, 1), `${arm} key-frame ${index}`);
  }

  /** Teach-in: the arm's current posture as a key-frame at ``timeText`` s, or 1 s after the trajectory's end. */
  async teach(arm, timeText) {
    const track = this.traj.tracks[this.trackIndex(arm)];
    const given = valueOf(timeText);
    if (given !== null && typeof given !== "number") {
      toast(`${arm} teach-in time: a number of seconds, or empty for the end + 1 s`);
      return;
    }
    const time = given ?? (track.keyframes.length || this.traj.tracks.some((t) => t.keyframes.length) ? snap(duration(this.traj) + 1) : 0);
    let kf;
    try {
      kf = await api.posture(arm, time, track.space);
    } catch (exc) {
      toast(`${arm} posture: ${exc.message}`);
      return;
    }
    if (this.live) {
      try {
        this.show(await api.insertKeyframe(this.traj.id, arm, kf), false);
      } catch (exc) {
        this.refused(exc, `${arm} teach-in`, "");
      }
      return;
    }
    try {
      insertSorted(track.keyframes, kf);
    } catch (exc) {
      toast(`${arm} teach-in: ${exc.message}`);
      return;
    }
    await this.change((t) => { t.tracks[this.trackIndex(arm)].keyframes = insertSorted(t.tracks[this.trackIndex(arm)].keyframes, kf); }, `${arm} teach-in`);
  }

  async addTrack() {
    const arm = this.armSelect.value;
    if (!arm) {
      toast("every arm of the cell has a track already");
      return;
    }
    await this.change((t) => t.tracks.push({ arm, space: this.spaceSelect.value, keyframes: [] }), `track of ${arm}`);
  }

  async removeTrack(arm) {
    await this.change((t) => t.tracks.splice(this.trackIndex(arm), 1), `track of ${arm}`);
  }

  async save() {
    const t = this.traj;
    try {
      const out = t.id == null ? await api.createTrajectory(api.bodyOf(t)) : await api.replaceTrajectory(t.id, api.bodyOf(t));
      this.fieldError = null;
      this.show(out, false);
      // The address names the stored trajectory (without reopening the view: the preview stays).
      history.replaceState(null, "", `#/keyframes/${out.id}`);
      toast(`trajectory ${out.id} "${out.name}" stored`, "info", 3000);
      this.refreshList();
    } catch (exc) {
      this.refused(exc, "save");
    }
  }

  async copy(id) {
    try {
      const out = await api.copyTrajectory(id);
      toast(`copied as trajectory ${out.id} "${out.name}"`, "info", 3000);
      location.hash = `#/keyframes/${out.id}`;
    } catch (exc) {
      toast(`copy: ${exc.message}`);
    }
  }

  async remove(id, name) {
    if (!window.confirm(`Delete trajectory ${id} "${name}"?`)) return;
    try {
      await api.deleteTrajectory(id);
    } catch (exc) {
      toast(`delete: ${exc.message}`);
      return;
    }
    if (this.traj.id === id) location.hash = "#/keyframes";
    else this.refreshList();
  }

  // -- plan and preview ----------------------------------------------------------------------------------------

  async runPlan() {
    this.planNote.textContent = "planning…";
    this.planNote.dataset.state = "planning";
    let plan;
    try {
      plan = await api.plan(api.definitionOf(this.traj));
    } catch (exc) {
      this.planNote.textContent = "";
      delete this.planNote.dataset.state;
      this.refused(exc, "plan");
      return;
    }
    this.plan = plan;
    this.planStale = false;
    this.planNote.classList.remove("stale");
    this.exposed.plan = plan;
    this.exposed.plans += 1;
    this.planNote.dataset.state = plan.feasible ? "feasible" : "infeasible";
    this.planNote.textContent = plan.feasible
      ? `feasible: ${fmt(plan.duration, 3)} s, ${plan.samples} samples at ${fmt(plan.period * 1000, 0)} ms, every check passed`
      : `not feasible: ${plan.violations.length} violation${plan.violations.length === 1 ? "" : "s"}`;
    clear(this.violationList, ...plan.violations.map((v, i) => h("li", { dataset: { arm: v.arm, check: v.check, index: String(i) } },
      h("strong", { text: `${v.arm} ${v.check}` }),
      ` at ${fmt(v.time, 3)} s, key-frames ${v.segment[0]}–${v.segment[1]}: ${v.message}`,
      v.needed_duration != null ? [
        h("span.kf-needed", { text: ` — give the segment at least ${fmt(v.needed_duration, 3)} s ` }),
        h("button", { text: "Apply", dataset: { action: "fix" }, on: { click: () => this.fix(v) } }),
      ] : null)));
    clear(this.peaks, h("table.kf-peaks-table", {},
      h("thead", {}, h("tr", {}, ["arm", "peak velocity / limit", "peak acceleration / limit"].map((c) => h("th", { text: c })))),
      h("tbody", {}, plan.arms.map((a) => h("tr", { dataset: { arm: a } },
        h("td", { text: a }), h("td", { text: fmt(plan.peak_velocity[a], 3) }), h("td", { text: fmt(plan.peak_acceleration[a], 3) }))))));
    this.preview.setPlan(plan);
    this.slider.max = String(plan.preview_times.length - 1);
    this.slider.disabled = false;
    this.playButton.disabled = false;
    this.render();
  }

  /** A violation's needed duration applied: the later key-frames of its arm shifted; then planned again. */
  async fix(violation) {
    const fixed = applyNeededDuration(this.traj.tracks, violation);
    if (!fixed) return;
    const ok = await this.change((t) => { t.tracks = fixed.tracks; }, `${violation.arm} segment ${violation.segment.join("–")}`);
    if (ok) await this.runPlan();
  }

  togglePlay() {
    if (this.preview.playing) this.preview.pause();
    else this.preview.play();
    this.playButton.textContent = this.preview.playing ? "Pause" : "Play";
  }

  // -- execution -----------------------------------------------------------------------------------------------

  stored(what) {
    if (this.traj.id == null || this.draft) {
      toast(`${what}: save the trajectory first (what runs is the stored trajectory)`);
      return false;
    }
    return true;
  }

  async approach() {
    if (!this.stored("move to start")) return;
    try {
      await api.approach(this.traj.id);
      toast("moving every arm of the trajectory to its first key-frame", "info", 3000);
    } catch (exc) {
      toast(`move to start: ${exc.message}`);
    }
  }

  async execute() {
    if (!this.stored("execute")) return;
    const body = { record: this.recordBox.checked };
    const name = this.datasetInput.value.trim();
    if (name) body.dataset_name = name;
    let run;
    try {
      run = await api.execute(this.traj.id, body);
    } catch (exc) {
      const violations = exc.body?.details?.violations;
      toast(`execute: ${exc.message}${violations ? ` (${violations.length} violations: Plan shows them)` : ""}`);
      return;
    }
    this.follow(run);
  }

  follow(run) {
    clearTimeout(this.runTimer);
    this.showRun(run);
    const poll = async () => {
      try {
        run = await api.getRun(run.id);
      } catch (exc) {
        toast(`run ${run.id}: ${exc.message}`);
        return;
      }
      this.showRun(run);
      if (ENDED.has(run.state)) this.refreshRuns();
      else this.runTimer = setTimeout(poll, RUN_POLL_MS);
    };
    if (!ENDED.has(run.state)) this.runTimer = setTimeout(poll, RUN_POLL_MS);
  }

  showRun(run) {
    if (this.run?.id !== run.id) this.exposed.runSeen = [];
    this.run = run;
    this.exposed.run = run;
    this.exposed.runSeen.push({ state: run.state, t: run.t });
    this.progress.max = Math.max(run.duration, 1e-9);
    this.progress.value = Math.min(run.t, run.duration);
    this.progress.dataset.t = String(run.t);
    this.runNote.dataset.state = run.state;
    this.runNote.textContent = `run ${run.id}: ${run.state} · ${fmt(run.t, 2)} of ${fmt(run.duration, 2)} s`
      + `${run.reason ? ` · ${run.reason}` : ""}${run.dataset_id ? ` · data set ${run.dataset_id}` : ""}`;
    this.runNote.classList.toggle("error", run.state === "failed");
    this.runButtons.pause.disabled = run.state !== "running";
    this.runButtons.resume.disabled = run.state !== "paused";
    this.runButtons.abort.disabled = ENDED.has(run.state);
    clear(this.tracking, run.tracking.length ? h("table.kf-tracking-table", {},
      h("thead", {}, h("tr", {}, ["arm", "tracking p50", "p99", "max", "samples"].map((c) => h("th", { text: c })))),
      h("tbody", {}, run.tracking.map((e) => h("tr", { dataset: { arm: e.arm } },
        h("td", { text: e.arm }), h("td", { text: `${fmt(e.p50, 3)} ${e.unit}` }), h("td", { text: `${fmt(e.p99, 3)} ${e.unit}` }),
        h("td", { text: `${fmt(e.max, 3)} ${e.unit}` }), h("td", { text: String(e.samples) }))))) : null);
  }

  async command(c) {
    if (!this.run) return;
    try {
      this.showRun(await api.runCommand(this.run.id, c));
    } catch (exc) {
      toast(`${c}: ${exc.message}`);
    }
  }

  async refreshRuns() {
    if (this.traj.id == null) {
      clear(this.runsBox);
      return;
    }
    let runs;
    try {
      runs = await api.listRuns(this.traj.id);
    } catch (exc) {
      toast(`runs: ${exc.message}`);
      return;
    }
    clear(this.runsBox, runs.data.length ? h("table.kf-runs-table", {},
      h("thead", {}, h("tr", {}, ["run", "state", "duration s", "tracking p99", "reason"].map((c) => h("th", { text: c })))),
      h("tbody", {}, runs.data.map((r) => h("tr", { dataset: { run: String(r.id), state: r.state } },
        h("td", { text: String(r.id) }), h("td", { text: r.state }), h("td", { text: fmt(r.duration, 2) }),
        h("td", { text: r.tracking.map((e) => `${e.arm} ${fmt(e.p99, 3)} ${e.unit}`).join(", ") || "—" }),
        h("td", { text: r.reason ?? "" })))))
      : h("p.muted", { text: "no runs of this trajectory yet" }));
  }

  dispose() {
    clearTimeout(this.runTimer);
    this.preview.dispose();
    if (window.__aramisKeyframes === this.exposed) delete window.__aramisKeyframes;
  }
}

export async function mount(root, { path }) {
  ensureStyle("css/keyframes.css");
  const geometry = await get("/api/cell/geometry");
  // three.js with the view, not with the shell (as the Cell view).
  const [{ CellScene, THREE }, { Preview }] = await Promise.all([import("../cell3d/scene.js"), import("../keyframes/preview.js")]);
  const editor = new KeyframeEditor(root, geometry, { CellScene, THREE, Preview });
  editor.render();
  await editor.refreshList();
  if (path[0]) await editor.open(Number(path[0]));
  return () => editor.dispose();
}
