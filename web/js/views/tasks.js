// The task editor (thesis 5.6, fig. 5.5): a task pattern as one track per manipulator, each a sequence of
// tasklets (eq. 5.5-5.8) ending at delimiting events, and relations between tracks (eq. 5.4: <, =, ≠).
//
// Routes: #/tasks (a new task), #/tasks/<id> (a stored one; a built-in one, e.g. knot tying, is a read-only
// template that "Copy" turns into an editable task). The task is the service's JSON (services/skill_learning/
// core/tasks.py); every edit is a new version of it (timeline/model.js), kept for undo (timeline/history.js),
// drawn (timeline/render.js) and validated, debounced, by POST /api/skill_learning/tasks/validate; each
// problem is drawn on the block its path names and listed. The side panel's fields come from the task's JSON
// schema (timeline/schema_form.js). Saving is the service's: what it refuses, it says why, and that is shown.
import { h, clear, ensureStyle } from "../dom.js";
import { toast } from "../toast.js";
import { History } from "../timeline/history.js";
import { attachEditor } from "../timeline/editor.js";
import * as model from "../timeline/model.js";
import { drawTimeline, RELATION_SYMBOLS, TYPE_LABELS } from "../timeline/render.js";
import { schemaFields } from "../timeline/schema_form.js";
import * as api from "../timeline/tasks_api.js";

export const title = "Tasks";

const VALIDATE_DELAY_MS = 300;
const TYPE_HELP = {
  linear: "linear movement, eq. 5.5",
  "2d": "2-D movement, eq. 5.6",
  force: "force, eq. 5.7",
  synchronized: "bound to a 2-D tasklet of another track, eq. 5.8",
};
const widthsKey = (id) => `aramis.tasks.widths.${id}`;

function loadWidths(id) {
  try {
    return JSON.parse(localStorage.getItem(widthsKey(id)) || "{}") || {};
  } catch {
    return {};
  }
}

class TaskEditor {
  constructor(root, schema) {
    this.root = root;
    this.schema = schema;
    this.history = new History();
    this.doc = { task: model.emptyTask(), widths: {} };
    this.meta = { id: null, builtin: null };
    this.saved = null;
    this.selected = null;
    this.problems = [];
    this.validated = null; // the task the problems are of
    this.validation = "pending";
    this.vseq = 0;
    this.vtimer = null;
    this.zoom = 1;
    this.build();
  }

  get readonly() {
    return this.meta.builtin != null;
  }

  // -- layout of the page -------------------------------------------------------------------------------------

  build() {
    const types = this.schema.$defs?.TaskletType?.enum ?? Object.keys(TYPE_LABELS);
    const relTypes = this.schema.$defs?.RelationType?.enum ?? Object.keys(RELATION_SYMBOLS);
    this.list = h("ul.task-list", { id: "task-list" });
    this.heading = h("h2.task-title", { id: "task-title" });
    this.banner = h("div.banner", { id: "readonly-banner", hidden: true });
    this.status = h("span.save-status", { id: "save-status", role: "status" });
    this.validity = h("span.validity", { id: "validity" });
    this.dirtyMark = h("span.dirty", { id: "dirty" });
    const button = (id, text, onClick, cls = "") => h(`button${cls}`, { id, type: "button", text, on: { click: onClick } });
    this.buttons = {
      save: button("save", "Save", () => this.save(), ".primary"),
      copy: button("copy", "Copy", () => this.copy()),
      del: button("delete", "Delete", () => this.remove(), ".danger"),
      undo: button("undo", "↶ Undo", () => this.undo()),
      redo: button("redo", "↷ Redo", () => this.redo()),
      track: button("add-track", "+ Track", () => this.edit((d) => ({ ...d, task: model.addTrack(d.task) }))),
      // thesis 5.7.4: the stored task's knowledge instantiated at a new place (views/skills.js)
      instantiate: button("instantiate", "Instantiate…", () => { location.hash = `#/skills/${this.meta.id}`; }),
    };
    // nothing to instantiate until a stored task is shown (a click before the first load went to #/skills/null)
    this.buttons.instantiate.disabled = true;
    this.buttons.undo.title = "Ctrl+Z";
    this.buttons.redo.title = "Ctrl+Shift+Z";
    this.relationType = h("select", { id: "relation-type", title: "the relation a drag from a tasklet's handle draws" },
      relTypes.map((t) => h("option", { value: t, text: `${RELATION_SYMBOLS[t] ?? ""} ${t}` })));
    this.palette = h("div.palette", { id: "palette" },
      this.buttons.track,
      h("span.muted", { text: "drag onto a track" }),
      types.map((t) => h("div.palette-item", { class: `type-${t}`, dataset: { paletteType: t }, title: TYPE_HELP[t] ?? t, text: TYPE_LABELS[t] ?? t })),
      h("span.spacer"),
      h("span.zoom", {}, "zoom ",
        button("zoom-out", "−", () => this.setZoom(this.zoom / 1.25)),
        button("zoom-fit", "fit", () => this.fit()),
        button("zoom-in", "+", () => this.setZoom(this.zoom * 1.25))),
      h("label.relation-pick", {}, "relation ", this.relationType));
    this.scroll = h("div.timeline-scroll", { id: "timeline" });
    this.note = h("p.muted.timeline-note");
    this.problemList = h("ul.problem-list", { id: "problems" });
    this.problemHead = h("h3", { text: "Problems" });
    this.panel = h("aside.side-panel", { id: "panel" });
    this.root.append(h("div.tasks-view", {},
      h("aside.task-browser", {},
        h("div.browser-head", {}, h("h2", { text: "Task patterns" }),
          h("a.button", { href: "#/tasks", id: "new-task", text: "New" })),
        // beside the list, not in the editor's toolbar: a wider toolbar wraps and moves the timeline under a drag
        h("div.browser-actions", {}, this.buttons.instantiate),
        this.list),
      h("section.task-editor", {},
        h("div.toolbar", {}, this.heading, this.dirtyMark, h("span.spacer"), this.validity, this.buttons.undo, this.buttons.redo,
          this.buttons.save, this.buttons.copy, this.buttons.del),
        this.banner,
        this.status,
        this.palette,
        this.scroll,
        this.note,
        h("section.problems", {}, this.problemHead, this.problemList)),
      this.panel));
    this.detach = attachEditor({
      scroll: this.scroll,
      palette: this.palette,
      current: () => ({ svg: this.svg, layout: this.layout, task: this.doc.task, readonly: this.readonly }),
      actions: {
        select: (sel, { redraw = true } = {}) => {
          this.selected = sel;
          if (redraw) this.render();
        },
        insert: (type, k, index) => {
          let id = null;
          this.edit((d) => {
            const [task, newId] = model.insertTasklet(d.task, k, index, type);
            id = newId;
            return { ...d, task };
          });
          this.select({ kind: "tasklet", id });
        },
        move: (id, k, index) => this.edit((d) => {
          const before = model.locate(d.task, id);
          const task = model.moveTasklet(d.task, id, k, index);
          const after = model.locate(task, id);
          return before && after && before[0] === after[0] && before[1] === after[1] ? null : { ...d, task };
        }),
        resize: (id, units) => this.edit((d) => ({ ...d, widths: { ...d.widths, [id]: units } })),
        relate: (source, target) => {
          let index = null;
          this.edit((d) => {
            const [task, r] = model.addRelation(d.task, this.relationType.value, source, target);
            index = r;
            return { ...d, task };
          });
          if (index !== null) this.select({ kind: "relation", index });
        },
      },
    });
    this.onKey = (event) => this.key(event);
    document.addEventListener("keydown", this.onKey);
    // A reload or a closed tab would lose what is not stored; the browser asks first.
    this.onUnload = (event) => {
      if (!this.readonly && this.dirty && this.doc.task.tracks.length) event.preventDefault();
    };
    window.addEventListener("beforeunload", this.onUnload);
  }

  destroy() {
    this.detach();
    document.removeEventListener("keydown", this.onKey);
    window.removeEventListener("beforeunload", this.onUnload);
    clearTimeout(this.vtimer);
    this.vseq++;
  }

  setZoom(zoom) {
    this.zoom = Math.min(2.5, Math.max(0.35, zoom));
    this.render();
  }

  /** The zoom that shows the whole task in the timeline's width (or as much as is readable), at most 1. */
  fit() {
    const { layout } = drawTimeline(this.doc.task, { widths: this.doc.widths, zoom: 1 });
    const g = layout.geometry;
    const room = this.scroll.clientWidth - g.header - g.pad / 2;
    const need = layout.width - g.header - g.pad;
    // Not below 0.6: a block 1 unit wide still shows its id ("assistant.1").
    this.setZoom(need > 0 && room > 0 ? Math.max(0.6, Math.min(1, room / need)) : 1);
  }

  // -- opening, saving --------------------------------------------------------------------------------------

  async open(id) {
    if (id === undefined || id === "new") {
      this.doc = { task: model.emptyTask(), widths: {} };
      this.meta = { id: null, builtin: null };
      this.saved = null;
    } else {
      let stored;
      try {
        stored = await api.getTask(id);
      } catch (exc) {
        clear(this.scroll, h("p.error", { id: "open-error", text: `Task ${id} cannot be opened: ${exc.message}` }));
        this.heading.textContent = `task ${id}`;
        this.refreshList();
        return;
      }
      this.take(stored, loadWidths(stored.id));
    }
    this.fit(); // a stored task opens whole; zoom in to read its labels
    this.validateSoon(0);
    this.refreshList();
  }

  take(stored, widths = this.doc.widths) {
    this.meta = { id: stored.id, builtin: stored.builtin ?? null };
    this.doc = { task: api.bodyOf(stored), widths };
    this.saved = JSON.stringify(this.doc.task);
  }

  async refreshList() {
    let body;
    try {
      body = await api.listTasks();
    } catch (exc) {
      clear(this.list, h("li.error", { text: `the stored tasks cannot be listed: ${exc.message}` }));
      return;
    }
    clear(this.list, body.data.map((t) => h("li", { class: t.id === this.meta.id ? "current" : "", dataset: { taskId: String(t.id) } },
      h("a", { href: `#/tasks/${t.id}` },
        h("span.name", { text: t.name }),
        h("span.meta", {}, t.builtin ? h("span.tag", { text: "template" }) : null,
          `#${t.id} · ${t.tracks.length} tracks · ${t.tracks.reduce((n, tr) => n + tr.tasklets.length, 0)} tasklets`)))));
    if (!body.data.length) this.list.append(h("li.muted", { text: "no stored tasks" }));
  }

  setStatus(text, kind = "") {
    this.status.textContent = text;
    this.status.dataset.kind = kind;
  }

  async save() {
    if (this.readonly) return;
    const creating = this.meta.id == null;
    this.buttons.save.disabled = true;
    this.setStatus("saving…");
    const sent = this.doc.task;
    try {
      const stored = creating ? await api.createTask(sent) : await api.updateTask(this.meta.id, sent);
      if (this.doc.task === sent) this.take(stored);
      else {
        // Edited while the request was out: keep the edit, which is unsaved now.
        this.meta = { id: stored.id, builtin: stored.builtin ?? null };
        this.saved = JSON.stringify(api.bodyOf(stored));
      }
      localStorage.setItem(widthsKey(stored.id), JSON.stringify(this.doc.widths));
      // The URL names the task now; replaceState, because a hash change would open it afresh (and lose undo).
      history.replaceState(null, "", `#/tasks/${stored.id}`);
      this.setStatus(`${creating ? "created" : "saved"} task ${stored.id}`, "ok");
      this.refreshList();
    } catch (exc) {
      this.setStatus(`not saved: ${exc.message}${exc.field ? ` (field ${exc.field})` : ""}`, "error");
      const problems = exc.body?.details?.problems;
      if (exc.status === 422 && Array.isArray(problems)) {
        this.problems = problems;
        this.validated = this.doc.task;
        this.validation = "done";
      }
    }
    this.render();
  }

  async copy() {
    if (this.meta.id == null) return;
    this.setStatus("copying…");
    try {
      const stored = await api.copyTask(this.meta.id);
      localStorage.setItem(widthsKey(stored.id), JSON.stringify(this.doc.widths));
      toast(`copied "${this.doc.task.name}" to "${stored.name}" (task ${stored.id})${this.dirty ? "; the copy is of the stored version" : ""}`, "info");
      location.hash = `#/tasks/${stored.id}`;
    } catch (exc) {
      this.setStatus(`not copied: ${exc.message}`, "error");
    }
  }

  async remove() {
    if (this.meta.id == null || this.readonly) return;
    const b = this.buttons.del;
    if (!b.dataset.armed) {
      // A second click confirms: a dialog would block the page, and a stored task is worth one more click.
      b.dataset.armed = "1";
      b.textContent = "Delete: click again";
      setTimeout(() => {
        delete b.dataset.armed;
        b.textContent = "Delete";
      }, 4000);
      return;
    }
    try {
      await api.deleteTask(this.meta.id);
      localStorage.removeItem(widthsKey(this.meta.id));
      toast(`deleted task ${this.meta.id} "${this.doc.task.name}"`, "info");
      location.hash = "#/tasks";
    } catch (exc) {
      this.setStatus(`not deleted: ${exc.message}`, "error");
    }
  }

  get dirty() {
    return this.saved === null ? true : JSON.stringify(this.doc.task) !== this.saved;
  }

  // -- edits and history ------------------------------------------------------------------------------------

  /** ``fn(doc)`` -> the next version, or null for no change. */
  edit(fn) {
    if (this.readonly) return;
    const next = fn(this.doc);
    if (!next) return;
    this.history.push(this.doc);
    this.doc = next;
    this.changed();
  }

  changed() {
    if (this.meta.id != null) localStorage.setItem(widthsKey(this.meta.id), JSON.stringify(this.doc.widths));
    this.render();
    this.validateSoon();
  }

  undo() {
    const prev = this.history.undo(this.doc);
    if (!prev) return;
    this.doc = prev;
    this.changed();
  }

  redo() {
    const next = this.history.redo(this.doc);
    if (!next) return;
    this.doc = next;
    this.changed();
  }

  select(sel) {
    this.selected = sel;
    this.render();
  }

  deleteSelected() {
    const s = this.selected;
    if (!s) return;
    if (s.kind === "tasklet") this.edit((d) => ({ ...d, task: model.deleteTasklet(d.task, s.id) }));
    else if (s.kind === "relation") this.edit((d) => ({ ...d, task: model.deleteRelation(d.task, s.index) }));
    else if (s.kind === "track") this.edit((d) => ({ ...d, task: model.deleteTrack(d.task, s.index) }));
    this.select(null);
  }

  key(event) {
    const t = event.target;
    const typing = t instanceof HTMLElement && (t.isContentEditable || (["INPUT", "TEXTAREA", "SELECT"].includes(t.tagName) && t.type !== "checkbox"));
    if (typing) return; // the field's own undo and delete
    const mod = event.ctrlKey || event.metaKey;
    const key = event.key.toLowerCase();
    if (mod && key === "z") {
      event.preventDefault();
      if (event.shiftKey) this.redo();
      else this.undo();
    } else if (mod && key === "y") {
      event.preventDefault();
      this.redo();
    } else if ((event.key === "Delete" || event.key === "Backspace") && this.selected && !this.readonly) {
      event.preventDefault();
      this.deleteSelected();
    } else if (event.key === "Escape") {
      this.select(null);
    }
  }

  // -- validation -------------------------------------------------------------------------------------------

  validateSoon(delay = VALIDATE_DELAY_MS) {
    clearTimeout(this.vtimer);
    this.validation = "pending";
    this.renderValidity();
    this.vtimer = setTimeout(() => this.validate(), delay);
  }

  async validate() {
    const seq = ++this.vseq;
    const task = this.doc.task;
    try {
      const result = await api.validateTask(task);
      if (seq !== this.vseq) return; // a later edit's answer decides
      this.problems = result.problems;
      this.validation = "done";
    } catch (exc) {
      if (seq !== this.vseq) return;
      this.problems = [];
      this.validation = "failed";
      this.setStatus(`validation failed: ${exc.message}`, "error");
    }
    this.validated = task;
    this.render();
  }

  // -- drawing ----------------------------------------------------------------------------------------------

  groups() {
    return model.groupProblems(this.validated ?? this.doc.task, this.problems);
  }

  sanitizeSelection() {
    const s = this.selected;
    const task = this.doc.task;
    if (!s) return;
    if ((s.kind === "tasklet" && !model.locate(task, s.id)) || (s.kind === "relation" && !task.relations[s.index])
      || (s.kind === "track" && !task.tracks[s.index])) this.selected = null;
  }

  render() {
    const view = this.root.querySelector(".tasks-view");
    if (!view) return; // the view was left while its task was loading
    this.sanitizeSelection();
    const task = this.doc.task;
    const groups = this.groups();
    this.heading.textContent = task.name || "(no name)";
    this.dirtyMark.textContent = this.readonly ? "" : this.dirty ? (this.meta.id == null ? "● not stored yet" : "● unsaved changes") : `stored as task ${this.meta.id}`;
    this.dirtyMark.dataset.dirty = this.dirty ? "1" : "0";
    view.classList.toggle("readonly", this.readonly);
    this.banner.hidden = !this.readonly;
    if (this.readonly) {
      clear(this.banner,
        h("b", { text: `Built-in template "${task.name}" (${this.meta.builtin}): read-only.` }),
        " It changes only with the code; copy it to get a task you can edit. ",
        h("button.primary", { type: "button", id: "copy-template", text: "Copy to edit", on: { click: () => this.copy() } }));
    }
    this.buttons.save.disabled = this.readonly;
    this.buttons.copy.disabled = this.meta.id == null;
    this.buttons.instantiate.disabled = this.meta.id == null || this.dirty;
    this.buttons.del.disabled = this.readonly || this.meta.id == null;
    this.buttons.undo.disabled = this.readonly || !this.history.canUndo;
    this.buttons.redo.disabled = this.readonly || !this.history.canRedo;
    this.buttons.track.disabled = this.readonly;
    this.relationType.disabled = this.readonly;
    this.palette.classList.toggle("disabled", this.readonly);

    const focus = document.activeElement && this.panel.contains(document.activeElement) ? document.activeElement.name : null;
    const { svg, layout } = drawTimeline(task, { widths: this.doc.widths, problems: groups, selected: this.selected, editable: !this.readonly, zoom: this.zoom });
    this.svg = svg;
    this.layout = layout;
    if (!task.tracks.length) {
      clear(this.scroll, svg, h("p.empty-hint", { text: "No tracks yet: add one track per manipulator (+ Track), then drag tasklets from the palette onto them." }));
    } else {
      clear(this.scroll, svg);
    }
    this.note.textContent = layout.cyclic
      ? "The order constraints cannot all hold (see the problems); the tracks are drawn in their own order only."
      : "Drag a tasklet to move it, its right edge to resize it, the dot on its top edge to a tasklet of another track for a relation. Delete removes the selection.";
    this.renderProblems(groups);
    this.renderValidity();
    this.renderPanel(groups);
    if (focus) this.panel.querySelector(`[name="${CSS.escape(focus)}"]`)?.focus();
  }

  renderValidity() {
    const n = this.problems.length;
    const state = this.validation === "pending" ? "pending" : this.validation === "failed" ? "failed" : n ? "invalid" : "valid";
    this.validity.dataset.state = state;
    this.validity.textContent = { pending: "checking…", failed: "not checked", invalid: `${n} problem${n === 1 ? "" : "s"}`, valid: "valid" }[state];
  }

  renderProblems(groups) {
    const rows = [];
    const describe = (p) => {
      const w = p.where;
      if (w.kind === "tasklet") return ["tasklet", w.id, { kind: "tasklet", id: w.id }];
      if (w.kind === "track") return ["track", this.doc.task.tracks[w.index]?.manipulator ?? w.index, { kind: "track", index: w.index }];
      if (w.kind === "relation") {
        const r = this.doc.task.relations[w.index];
        return ["relation", r ? `${r.source} ${RELATION_SYMBOLS[r.type] ?? r.type} ${r.target}` : w.index, { kind: "relation", index: w.index }];
      }
      return ["task", p.path || "task", null];
    };
    const all = [...groups.tasklet.values(), ...groups.track.values(), ...groups.relation.values()].flat().concat(groups.task);
    for (const p of all) {
      const [kind, name, sel] = describe(p);
      rows.push(h("li", { dataset: { kind, block: String(name), code: p.code, path: p.path }, on: { click: () => sel && this.select(sel) } },
        h("span.where", { text: `${kind} ${name}` }), h("span.msg", { text: p.message }), h("code", { text: p.code })));
    }
    this.problemHead.textContent = all.length ? `Problems (${all.length})` : "Problems";
    clear(this.problemList, rows.length ? rows : h("li.none", { text: this.validation === "done" ? "none: the service accepts this task" : "—" }));
  }

  // -- the side panel ---------------------------------------------------------------------------------------

  renderPanel(groups) {
    const s = this.selected;
    const task = this.doc.task;
    const disabled = this.readonly;
    const fieldProblems = (list) => {
      const map = new Map();
      const general = [];
      for (const p of list || []) {
        if (p.where.field) {
          if (!map.has(p.where.field)) map.set(p.where.field, []);
          map.get(p.where.field).push(p.message);
        } else general.push(p.message);
      }
      return [map, general];
    };
    const generalList = (general) => general.length ? h("ul.panel-problems", {}, general.map((m) => h("li", { text: m }))) : null;
    let fields = new Map();
    if (s?.kind === "tasklet") {
      const at = model.locate(task, s.id);
      const t = task.tracks[at[0]].tasklets[at[1]];
      const [map, general] = fieldProblems(groups.tasklet.get(t.id));
      fields = map;
      const others = task.tracks.filter((_, k) => k !== at[0]).flatMap((tr) => tr.tasklets);
      const hide = new Set();
      if (t.type !== "synchronized" && t.partner == null) hide.add("partner");
      for (const f of Object.values(model.EVENT_FIELDS)) if (model.EVENT_FIELDS[t.event?.type] !== f && t.event?.[f] == null) hide.add(`event.${f}`);
      clear(this.panel,
        h("h3", { text: `Tasklet ${t.id}` }),
        h("p.muted", { text: `track ${task.tracks[at[0]].manipulator}, position ${at[1] + 1} · ${TYPE_HELP[t.type] ?? t.type}` }),
        generalList(general),
        h("form.schema-form", { dataset: { form: "tasklet" }, on: { submit: (e) => e.preventDefault() } },
          schemaFields(this.schema, "Tasklet", t, {
            disabled, hide, problems: map,
            choices: {
              partner: others.filter((o) => o.type === "2d").map((o) => o.id),
              "event.ref": others.map((o) => o.id),
            },
            onChange: (path, value) => {
              const renamed = path === "id" && value && value !== t.id;
              if (renamed) this.selected = { kind: "tasklet", id: value }; // the selection follows the new id
              this.edit((d) => ({
                task: model.setTaskletField(d.task, t.id, path, value),
                widths: renamed && t.id in d.widths ? { ...d.widths, [value]: d.widths[t.id] } : d.widths,
              }));
            },
          }),
          h("label.schema-field", { dataset: { field: "width" } },
            h("span.name", { text: "Drawn width" }),
            h("input", {
              type: "number", name: "width", min: 0.45, step: 0.05, disabled, value: String(this.doc.widths[t.id] ?? 1),
              on: { change: (e) => { const v = Number(e.target.value); if (v > 0) this.edit((d) => ({ ...d, widths: { ...d.widths, [t.id]: v } })); } },
            }),
            h("span.help", { text: "units on the timeline; the editor's, not part of the task" }))),
        disabled ? null : h("div.panel-actions", {},
          h("button.danger", { type: "button", id: "delete-tasklet", text: "Delete tasklet", on: { click: () => this.deleteSelected() } })));
    } else if (s?.kind === "relation") {
      const r = task.relations[s.index];
      const [map, general] = fieldProblems(groups.relation.get(s.index));
      fields = map;
      const ids = model.allIds(task);
      clear(this.panel,
        h("h3", { text: `Relation ${r.source} ${RELATION_SYMBOLS[r.type] ?? r.type} ${r.target}` }),
        h("p.muted", { text: "eq. 5.4: precedence <, synchronization =, exclusion ≠, between tasklets of different tracks" }),
        generalList(general),
        h("form.schema-form", { dataset: { form: "relation" }, on: { submit: (e) => e.preventDefault() } },
          schemaFields(this.schema, "Relation", r, {
            disabled, problems: map, choices: { source: ids, target: ids },
            onChange: (path, value) => this.edit((d) => ({ ...d, task: model.setRelationField(d.task, s.index, path, value) })),
          })),
        disabled ? null : h("div.panel-actions", {},
          h("button", { type: "button", id: "swap-relation", text: "Swap source and target", on: { click: () => this.edit((d) => ({ ...d, task: model.swapRelation(d.task, s.index) })) } }),
          h("button.danger", { type: "button", id: "delete-relation", text: "Delete relation", on: { click: () => this.deleteSelected() } })));
    } else if (s?.kind === "track") {
      const track = task.tracks[s.index];
      const [map, general] = fieldProblems(groups.track.get(s.index));
      fields = map;
      const cond = task.initial_condition[track.manipulator];
      clear(this.panel,
        h("h3", { text: `Track ${track.manipulator}` }),
        generalList(general),
        h("form.schema-form", { dataset: { form: "track" }, on: { submit: (e) => e.preventDefault() } },
          schemaFields(this.schema, "Track", track, {
            disabled, problems: map,
            onChange: (path, value) => this.edit((d) => ({ ...d, task: model.setTrackField(d.task, s.index, path, value) })),
          }),
          h("fieldset.schema-group", { dataset: { field: "condition" } },
            h("legend", { text: "Initial condition (thesis 5.6)" }),
            generalList(map.get("condition") || []),
            cond ? schemaFields(this.schema, "ManipulatorCondition", cond, {
              disabled, problems: map, prefix: "condition.",
              onChange: (path, value) => this.edit((d) => ({ ...d, task: model.setCondition(d.task, track.manipulator, path.replace(/^condition\./, ""), value) })),
            }) : h("button", { type: "button", disabled, text: "Add the initial condition", on: { click: () => this.edit((d) => ({ ...d, task: model.setCondition(d.task, track.manipulator, "gripper", "open") })) } }))),
        disabled ? null : h("div.panel-actions", {},
          h("button.danger", { type: "button", id: "delete-track", text: "Delete track", on: { click: () => this.deleteSelected() } })));
    } else {
      const own = new Set(["name", "description"]);
      const map = new Map();
      for (const p of groups.task) if (own.has(p.where.field)) map.set(p.where.field, [...(map.get(p.where.field) || []), p.message]);
      clear(this.panel,
        h("h3", { text: "Task" }),
        h("p.muted", { text: "Select a tasklet, a relation or a track header to edit it." }),
        generalList(groups.task.filter((p) => !own.has(p.where.field)).map((p) => p.message)),
        h("form.schema-form", { dataset: { form: "task" }, on: { submit: (e) => e.preventDefault() } },
          schemaFields(this.schema, "__task", task, {
            disabled, problems: map,
            onChange: (path, value) => this.edit((d) => ({ ...d, task: model.setTaskField(d.task, path, value) })),
          })));
    }
    // A problem of a field the panel has no input for (a track's tasklets, a hidden field) is listed on top.
    const shown = new Set([...this.panel.querySelectorAll("[data-field]")].map((e) => e.dataset.field));
    const orphans = [...fields].filter(([path]) => !shown.has(path)).flatMap(([, messages]) => messages);
    if (orphans.length) this.panel.querySelector("h3").after(generalList(orphans));
  }
}

export async function mount(root, { path }) {
  ensureStyle("css/tasks.css");
  const schema = await api.taskSchema();
  // The task itself is the schema's root; schemaFields reads models from $defs.
  schema.$defs = { ...schema.$defs, __task: { ...schema, $defs: undefined } };
  const editor = new TaskEditor(root, schema);
  await editor.open(path[0]);
  return () => editor.destroy();
}
