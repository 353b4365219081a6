// Skills (thesis 5.7.4-5.7.6): a task's learned knowledge instantiated at a new place, its schedule and the
// planner's checks, the preview in the 3-D cell, and its execution (services/skill_learning/skills_api.py).
//
// Routes: #/skills (the tasks), #/skills/<task id> (its skills and a new instantiation), #/skills/<task id>?skill=<id>.
//
// Choices, and why:
// * **Where the tracks start.** "where the arms stand" instantiates from the cell's state (the skill runs from
//   there at once); "at the demonstrations' starts" plans ahead: it sends no start of its own (``starts: {}``),
//   so the service starts each track at its first tasklet's learned start moved to the place, and the skill
//   needs "Move to start" first.
// * **The foot switch "skill"** is armed from here with the place of the form; a press instantiates it where the
//   arms stand and runs it, a second press aborts it (services/skill_learning/skill_switch.py).
// * **Nothing moves on a skill that failed a check:** Execute is disabled for it, and the service refuses it too.
// * The preview is the key-frame editor's (keyframes/preview.js): the skill's plan is a plan like any other.
//   The thread is drawn as the world model has it (services/device_sim/world.py: a straight string): from the
//   stitch at the new place to the tip of every gripper closed at the preview's time, so the page shows who
//   holds it when; the world model has no rope that winds, so neither has the preview.
//
// What the page shows is exposed for tests as window.__aramisSkills: the skill, the preview's time and joints,
// the newest run state and every state the page saw.
import { get, post, put } from "../api.js";
import { h, clear, fmt, ensureStyle } from "../dom.js";
import { toast } from "../toast.js";

export const title = "Skills";

const BASE = "/api/skill_learning";
const RUN_POLL_MS = 250;
const ENDED = new Set(["done", "failed", "stopped"]);
//: rad: a jaw below this is a closed gripper, as the world model reads it (services/device_sim/world.py JAW_CLOSED).
const JAW_CLOSED = 0.05;

class SkillsView {
  constructor(root, geometry, modules, taskId) {
    this.root = root;
    this.taskId = taskId;
    this.geometry = geometry;
    this.skill = null;
    this.run = null;
    this.exposed = { skill: null, preview: { time: null, index: null, arms: {} }, run: null, runSeen: [] };
    window.__aramisSkills = this.exposed;
    this.build(modules);
  }

  build(modules) {
    const num = (name, label, value, step) => h("label", {}, `${label} `,
      h("input", { type: "number", name, step, value, size: 7, "aria-label": name }));
    this.heading = h("h2", { id: "skill-task", text: `Task ${this.taskId}` });
    this.form = h("form.skill-form", { on: { submit: (e) => { e.preventDefault(); this.instantiate(); } } },
      h("fieldset", {}, h("legend", { text: "New place" }),
        num("anchor_x", "anchor x", "", "0.001"), num("anchor_y", "y", "", "0.001"), num("anchor_z", "z", "", "0.001"),
        h("span.muted", { text: " m (empty: where the demonstrations tied it)" }),
        h("br"),
        num("yaw_deg", "turned by", "0", "1"), h("span.muted", { text: " ° about the tissue normal" }),
        num("speed", " speed", "1", "0.05"), h("span.muted", { text: " of the demonstrated" })),
      h("fieldset", {}, h("legend", { text: "The tracks start" }),
        h("label", {}, h("input", { type: "radio", name: "start", value: "state", checked: true }), " where the arms stand"),
        h("label", {}, h("input", { type: "radio", name: "start", value: "learned" }), " at the demonstrations' starts, moved to the place (plan ahead)")),
      h("button.primary", { type: "submit", text: "Instantiate", dataset: { action: "instantiate" } }),
      h("button", { type: "button", text: "Arm the skill switch", dataset: { action: "arm" }, title: "a press of the foot switch \"skill\" instantiates this place where the arms stand and runs it; a second press aborts it",
        on: { click: () => this.arm() } }));
    this.armNote = h("p.skill-arm-note.muted", { role: "status" });
    this.note = h("p.skill-note", { role: "status" });
    this.warnings = h("ul.skill-warnings");
    this.violations = h("ul.skill-violations");
    this.schedule = h("div.skill-schedule");
    this.stage = h("div.kf-stage", { "aria-label": "3-D preview" });
    this.slider = h("input.kf-scrub", { type: "range", min: 0, max: 0, step: 1, value: 0, "aria-label": "preview time",
      disabled: true, on: { input: () => this.preview.show(Number(this.slider.value)) } });
    this.playButton = h("button", { text: "Play", dataset: { action: "play" }, disabled: true, on: { click: () => this.togglePlay() } });
    this.timeLabel = h("span.muted", { text: "— s" });
    this.buttons = {
      approach: h("button", { text: "Move to start", dataset: { action: "approach" }, disabled: true, on: { click: () => this.approach() } }),
      execute: h("button.primary", { text: "Execute", dataset: { action: "execute" }, disabled: true, on: { click: () => this.execute() } }),
      ...Object.fromEntries(["pause", "resume", "abort"].map((c) => [c,
        h(`button${c === "abort" ? ".danger" : ""}`, { text: c[0].toUpperCase() + c.slice(1), dataset: { action: c }, disabled: true,
          on: { click: () => this.command(c) } })])),
    };
    this.progress = h("progress.kf-progress", { max: 1, value: 0 });
    this.runNote = h("p.skill-run-note", { role: "status" });
    this.list = h("div.skill-list");
    this.root.append(h("section.skills-view", {},
      h("div.skills-head", {}, this.heading, h("a", { href: `#/tasks/${this.taskId}`, text: "the task's pattern" })),
      this.form, this.armNote, this.note, this.warnings, this.violations,
      h("div.kf-preview", {}, this.stage, h("div.kf-player", {}, this.playButton, this.slider, this.timeLabel)),
      h("h3", { text: "Schedule" }), this.schedule,
      h("div.skill-execute", {}, h("h3", { text: "Execute" }),
        h("div.kf-exec-bar", {}, this.buttons.approach, this.buttons.execute, this.buttons.pause, this.buttons.resume, this.buttons.abort),
        this.progress, this.runNote),
      h("h3", { text: "Skills of this task" }), this.list));
    this.preview = new modules.Preview(this.stage, this.geometry, modules);
    const THREE = modules.THREE;
    this.thread = new THREE.LineSegments(new THREE.BufferGeometry(), new THREE.LineBasicMaterial({ color: 0x1b5e20 }));
    this.preview.scene.scene.add(this.thread);
    this.THREE = THREE;
    this.preview.onChange((t, index) => {
      this.drawThread(index);
      this.slider.value = String(index);
      this.timeLabel.textContent = `${fmt(t, 3)} s`;
      this.stage.dataset.time = String(t);
      this.exposed.preview = { time: t, index, arms: this.preview.drawn() };
      this.playButton.textContent = this.preview.playing ? "Pause" : "Play";
    });
    get("/api/robot_gateway/arms").then((arms) => this.preview.standStill(arms.data))
      .catch((exc) => toast(`the arms' postures for the preview: ${exc.message}`));
  }

  async arm() {
    const body = await this.request();
    delete body.starts; // the switch starts where the arms stand
    try {
      this.showArmed(await put(`${BASE}/skills/armed`, { task_id: this.taskId, ...body }));
    } catch (exc) {
      toast(`arm the skill switch: ${exc.message}`);
    }
  }

  async refreshArmed() {
    try {
      this.showArmed(await get(`${BASE}/skills/armed`));
    } catch (exc) {
      this.armNote.textContent = `skill switch: ${exc.message}`;
    }
    if (!this.disposed) this.armTimer = setTimeout(() => this.refreshArmed(), 1000);
  }

  showArmed(status) {
    const a = status.armed;
    this.armNote.dataset.armed = a ? String(a.task_id) : "";
    const last = status.last;
    const lastText = last ? ` · last press: ${last.action ?? ""}${last.skill_id ? ` skill ${last.skill_id}` : ""}${last.state ? ` ${last.state}` : ""}${last.reason ? ` (${last.reason})` : ""}` : "";
    this.armNote.textContent = a
      ? `skill switch armed with task ${a.task_id}${a.task_id === this.taskId ? " (this one)" : ""} at ${a.anchor ? a.anchor.map((v) => fmt(v, 3)).join(", ") : "the demonstrations' place"}, turned ${fmt(a.yaw_deg, 1)}°${lastText}`
      : `skill switch not armed${lastText}`;
  }

  async load() {
    try {
      this.task = await get(`${BASE}/tasks/${this.taskId}`);
      this.heading.textContent = `Skills of “${this.task.name}”`;
    } catch (exc) {
      toast(`task ${this.taskId}: ${exc.message}`);
    }
    await this.refreshList();
    this.refreshArmed();
  }

  field(name) {
    return this.form.querySelector(`[name="${name}"]`);
  }

  async request() {
    const body = {};
    const anchor = ["anchor_x", "anchor_y", "anchor_z"].map((n) => this.field(n).value.trim());
    if (anchor.some((v) => v !== "")) body.anchor = anchor.map(Number);
    body.yaw_deg = Number(this.field("yaw_deg").value || 0);
    body.speed = Number(this.field("speed").value || 1);
    if (this.form.querySelector('[name="start"]:checked').value === "learned") body.starts = {};
    return body;
  }

  async instantiate() {
    for (const el of this.form.querySelectorAll('[aria-invalid="true"]')) el.removeAttribute("aria-invalid");
    this.note.dataset.state = "instantiating";
    this.note.textContent = "instantiating: the 2-D primitives at the fluid workers, then the planner's checks…";
    let skill;
    try {
      skill = await post(`${BASE}/tasks/${this.taskId}/skills`, await this.request());
    } catch (exc) {
      this.note.dataset.state = "refused";
      this.note.textContent = `refused: ${exc.message}`;
      const name = (exc.field || "").replace(/^anchor.*/, "anchor_x");
      this.field(name)?.setAttribute("aria-invalid", "true");
      toast(`instantiate: ${exc.message}`);
      return;
    }
    this.show(skill);
    await this.refreshList();
  }

  async open(id) {
    try {
      this.show(await get(`${BASE}/skills/${id}`));
    } catch (exc) {
      toast(`skill ${id}: ${exc.message}`);
    }
  }

  show(skill) {
    this.skill = skill;
    this.exposed.skill = skill;
    this.note.dataset.state = skill.feasible ? "feasible" : "infeasible";
    this.note.textContent = `skill ${skill.id}: ${skill.feasible ? "feasible, every check passed" : `not feasible, ${skill.violations.length} violations`}`
      + ` · ${fmt(skill.duration, 2)} s · instantiated in ${fmt(skill.timing.instantiate_s * 1000, 0)} ms, checked in ${fmt(skill.timing.check_s * 1000, 0)} ms`;
    clear(this.warnings, skill.warnings.map((w) => h("li", { text: w })));
    clear(this.violations, skill.violations.map((v) => h("li", { dataset: { tasklet: v.tasklet ?? "", check: v.check, arm: v.arm } },
      h("strong", { text: `${v.tasklet ?? (v.time === 0 ? "(the start)" : "(waiting)")} · ${v.track} (${v.arm}) · ${v.check}` }), ` at ${fmt(v.time, 3)} s: ${v.message}`)));
    const duration = Math.max(skill.duration, 1e-9);
    clear(this.schedule, h("table.skill-table", {},
      h("thead", {}, h("tr", {}, ["tasklet", "track", "source", "start s", "end s", ""].map((c) => h("th", { text: c })))),
      h("tbody", {}, skill.tasklets.map((t) => {
        const bad = skill.violations.some((v) => v.tasklet === t.id);
        return h("tr", { dataset: { tasklet: t.id }, class: bad ? "violated" : "" },
          h("td", { text: t.id }), h("td", { text: t.track }), h("td", { text: t.source }),
          h("td", { text: fmt(t.start, 2) }), h("td", { text: fmt(t.end, 2) }),
          h("td.bar-cell", {}, h("span.bar", { style: `margin-left:${(100 * t.start) / duration}%;width:${Math.max((100 * (t.end - t.start)) / duration, 0.5)}%` })));
      }))));
    this.preview.setPlan({ ...skill, arms: Object.values(skill.arms) });
    this.slider.max = String(skill.preview_times.length - 1);
    this.slider.disabled = false;
    this.playButton.disabled = false;
    this.buttons.execute.disabled = !skill.feasible;
    this.buttons.approach.disabled = !skill.feasible;
    const url = `#/skills/${this.taskId}?skill=${skill.id}`;
    if (location.hash !== url) history.replaceState(null, "", url);
    if (skill.run) this.follow(skill.run);
    else this.showRun(null);
  }

  /** The thread at preview sample ``index``: a strand from the stitch to each closed gripper's tip. */
  drawThread(index) {
    const skill = this.skill;
    if (!skill) return;
    const anchor = new this.THREE.Vector3(...skill.place.anchor);
    const points = [];
    const holders = [];
    for (const p of skill.preview) {
      if (!p.tip || !p.instrument) continue;
      if (p.instrument[index][3] < JAW_CLOSED) {
        points.push(anchor, new this.THREE.Vector3(...p.tip[index]));
        holders.push(p.arm);
      }
    }
    this.thread.geometry.dispose();
    this.thread.geometry = new this.THREE.BufferGeometry().setFromPoints(points);
    this.exposed.thread = holders;
  }

  togglePlay() {
    if (this.preview.playing) this.preview.pause();
    else this.preview.play();
    this.playButton.textContent = this.preview.playing ? "Pause" : "Play";
  }

  async approach() {
    try {
      await post(`${BASE}/skills/${this.skill.id}/approach`, {});
      toast("moving every arm of the skill to its start", "info", 3000);
    } catch (exc) {
      toast(`move to start: ${exc.message}`);
    }
  }

  async execute() {
    let out;
    try {
      out = await post(`${BASE}/skills/${this.skill.id}/execute`, {});
    } catch (exc) {
      toast(`execute: ${exc.message}`);
      return;
    }
    this.follow(out.run);
  }

  follow(run) {
    clearTimeout(this.timer);
    this.showRun(run);
    const id = this.skill.id;
    const poll = async () => {
      let got;
      try {
        got = await get(`${BASE}/skills/${id}`);
      } catch (exc) {
        toast(`skill ${id}: ${exc.message}`);
        return;
      }
      if (this.disposed || this.skill?.id !== id || !got.run) return;
      this.showRun(got.run);
      if (ENDED.has(got.run.state)) this.refreshList();
      else this.timer = setTimeout(poll, RUN_POLL_MS);
    };
    if (!ENDED.has(run.state)) this.timer = setTimeout(poll, RUN_POLL_MS);
  }

  showRun(run) {
    this.run = run;
    this.exposed.run = run;
    if (!run) {
      this.exposed.runSeen = [];
      this.progress.value = 0;
      this.runNote.textContent = "";
      delete this.runNote.dataset.state;
      for (const c of ["pause", "resume", "abort"]) this.buttons[c].disabled = true;
      return;
    }
    this.exposed.runSeen.push({ state: run.state, t: run.t });
    this.progress.max = Math.max(run.duration ?? 1, 1e-9);
    this.progress.value = Math.min(run.t ?? 0, run.duration ?? 0);
    this.runNote.dataset.state = run.state;
    const tracking = (run.tracking ?? []).map((e) => `${e.arm} p99 ${fmt(e.p99, 3)} ${e.unit}`).join(", ");
    this.runNote.textContent = `run ${run.id}: ${run.state} · ${fmt(run.t ?? 0, 2)} of ${fmt(run.duration ?? 0, 2)} s`
      + `${run.reason ? ` · ${run.reason}` : ""}${tracking ? ` · tracking ${tracking}` : ""}`;
    this.runNote.classList.toggle("error", run.state === "failed");
    this.buttons.pause.disabled = run.state !== "running";
    this.buttons.resume.disabled = run.state !== "paused";
    this.buttons.abort.disabled = ENDED.has(run.state);
  }

  async command(c) {
    try {
      this.showRun(await post(`${BASE}/skills/${this.skill.id}/${c}`, {}));
    } catch (exc) {
      toast(`${c}: ${exc.message}`);
    }
  }

  async refreshList() {
    let list;
    try {
      list = await get(`${BASE}/tasks/${this.taskId}/skills`);
    } catch (exc) {
      toast(`skills: ${exc.message}`);
      return;
    }
    clear(this.list, list.data.length ? h("table.skill-table", {},
      h("thead", {}, h("tr", {}, ["skill", "anchor", "turned °", "feasible", "duration s", "violations", "run"].map((c) => h("th", { text: c })))),
      h("tbody", {}, list.data.map((s) => h("tr", { dataset: { skill: String(s.id) } },
        h("td", {}, h("a", { href: "#", text: String(s.id), on: { click: (e) => { e.preventDefault(); this.open(s.id); } } })),
        h("td", { text: s.place.anchor.map((v) => fmt(v, 3)).join(", ") }), h("td", { text: fmt(s.place.yaw_deg, 1) }),
        h("td", { text: s.feasible ? "yes" : "no" }), h("td", { text: fmt(s.duration, 2) }),
        h("td", { text: String(s.violations) }), h("td", { text: s.run_id == null ? "—" : String(s.run_id) })))))
      : h("p.muted", { text: "no skills of this task yet" }));
  }

  dispose() {
    this.disposed = true; // a request still on its way sets no new timer
    clearTimeout(this.timer);
    clearTimeout(this.armTimer);
    this.preview.dispose();
    if (window.__aramisSkills === this.exposed) delete window.__aramisSkills;
  }
}

async function taskList(root) {
  const tasks = await get(`${BASE}/tasks`);
  root.append(h("section.skills-view", {}, h("h2", { text: "Skills: choose a task" }),
    h("ul.skill-tasks", {}, tasks.data.map((t) => h("li", {}, h("a", { href: `#/skills/${t.id}`, text: t.name }))))));
}

export async function mount(root, { path, query }) {
  ensureStyle("css/keyframes.css");
  ensureStyle("css/skills.css");
  if (!path[0]) {
    await taskList(root);
    return null;
  }
  const geometry = await get("/api/cell/geometry");
  const [{ CellScene, THREE }, { Preview }] = await Promise.all([import("../cell3d/scene.js"), import("../keyframes/preview.js")]);
  const view = new SkillsView(root, geometry, { CellScene, THREE, Preview }, Number(path[0]));
  await view.load();
  const skill = query.get("skill");
  if (skill) await view.open(Number(skill));
  return () => view.dispose();
}
