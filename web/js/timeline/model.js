// Edits of a task pattern (thesis 5.5, 5.6; services/skill_learning/core/tasks.py), as pure functions: each
// takes a task (the service's JSON shape) and returns a new one, so that the editor's history can keep every
// version and undo is a swap. Nothing here draws or calls the service.
//
// Ids never encode a position (core/tasks.py: "Ids do not encode the position"), so moving a tasklet keeps its
// id and breaks no reference; renaming one renames every reference to it (partner, a synced event's ref, the
// relations' source and target).

/** A deep copy: tasks are plain JSON. */
export const copy = (value) => JSON.parse(JSON.stringify(value));

export function emptyTask(name = "new task") {
  return { name, description: "", initial_condition: {}, tracks: [], relations: [] };
}

/** The end event a new tasklet of ``type`` gets: one that needs no other field, so a drop adds no problem. */
export function defaultEvent() {
  return { type: "movement_cluster", extremum: null, threshold_n: null, ref: null };
}

/** Which field of an event each event type uses (core/tasks.py, _check_event); the others must stay null. */
export const EVENT_FIELDS = { turning_point: "extremum", force_threshold: "threshold_n", synced: "ref" };

export function allIds(task) {
  return task.tracks.flatMap((t) => t.tasklets.map((x) => x.id));
}

/** Track index and tasklet index of ``id``, or null. */
export function locate(task, id) {
  for (let k = 0; k < task.tracks.length; k++) {
    const i = task.tracks[k].tasklets.findIndex((t) => t.id === id);
    if (i >= 0) return [k, i];
  }
  return null;
}

export function tasklet(task, id) {
  const at = locate(task, id);
  return at ? task.tracks[at[0]].tasklets[at[1]] : null;
}

/** ``<manipulator>.<n>`` with the first n not taken (fig. 5.21's numbering, as the built-in task uses). */
export function newTaskletId(task, manipulator) {
  const taken = new Set(allIds(task));
  for (let n = 1; ; n++) if (!taken.has(`${manipulator}.${n}`)) return `${manipulator}.${n}`;
}

const TRACK_DEFAULTS = [
  ["right", "dominant"],
  ["left", "subordinate"],
  ["assistant", "assistant"],
];

/** A track for the next manipulator (right, left, assistant, then arm<n>), with its initial condition. */
export function addTrack(task) {
  const out = copy(task);
  const taken = new Set(out.tracks.map((t) => t.manipulator));
  let [manipulator, role] = TRACK_DEFAULTS.find(([m]) => !taken.has(m)) || [null, "subordinate"];
  for (let n = 1; !manipulator; n++) if (!taken.has(`arm${n}`)) manipulator = `arm${n}`;
  const dominantTaken = out.tracks.some((t) => t.role === "dominant");
  if (role === "dominant" && dominantTaken) role = "subordinate";
  out.tracks.push({ manipulator, role, pre_programmed: false, tasklets: [] });
  if (!out.initial_condition[manipulator]) out.initial_condition[manipulator] = { gripper: "open", holds: null };
  return out;
}

export function deleteTrack(task, k) {
  const out = copy(task);
  const [gone] = out.tracks.splice(k, 1);
  const ids = new Set(gone.tasklets.map((t) => t.id));
  out.relations = out.relations.filter((r) => !ids.has(r.source) && !ids.has(r.target));
  if (!out.tracks.some((t) => t.manipulator === gone.manipulator)) delete out.initial_condition[gone.manipulator];
  return out;
}

/** Sets a field of track ``k``; a new manipulator name takes its initial condition along. */
export function setTrackField(task, k, field, value) {
  const out = copy(task);
  const track = out.tracks[k];
  if (field === "manipulator" && value !== track.manipulator) {
    const cond = out.initial_condition[track.manipulator];
    const shared = out.tracks.some((t, j) => j !== k && t.manipulator === track.manipulator);
    if (cond && !shared) delete out.initial_condition[track.manipulator];
    if (cond && !out.initial_condition[value]) out.initial_condition[value] = cond;
  }
  track[field] = value;
  return out;
}

export function setCondition(task, manipulator, field, value) {
  const out = copy(task);
  const cond = out.initial_condition[manipulator] || { gripper: "open", holds: null };
  cond[field] = value;
  out.initial_condition[manipulator] = cond;
  return out;
}

export function insertTasklet(task, k, index, type) {
  const out = copy(task);
  const track = out.tracks[k];
  const item = { id: newTaskletId(out, track.manipulator), type, label: "", event: defaultEvent(), partner: null };
  track.tasklets.splice(Math.max(0, Math.min(index, track.tasklets.length)), 0, item);
  return [out, item.id];
}

/** Moves ``id`` to track ``k`` at ``index`` (the index among the track's tasklets without it). */
export function moveTasklet(task, id, k, index) {
  const out = copy(task);
  const at = locate(out, id);
  if (!at) return out;
  const [item] = out.tracks[at[0]].tasklets.splice(at[1], 1);
  const list = out.tracks[k].tasklets;
  list.splice(Math.max(0, Math.min(index, list.length)), 0, item);
  return out;
}

/** Deletes the tasklet and the relations that name it; a partner or synced ref naming it stays, and the
 *  validation names it, because it is a field of another tasklet the user set. */
export function deleteTasklet(task, id) {
  const out = copy(task);
  const at = locate(out, id);
  if (!at) return out;
  out.tracks[at[0]].tasklets.splice(at[1], 1);
  out.relations = out.relations.filter((r) => r.source !== id && r.target !== id);
  return out;
}

function renameRefs(task, from, to) {
  for (const track of task.tracks) {
    for (const t of track.tasklets) {
      if (t.partner === from) t.partner = to;
      if (t.event && t.event.ref === from) t.event.ref = to;
    }
  }
  for (const r of task.relations) {
    if (r.source === from) r.source = to;
    if (r.target === from) r.target = to;
  }
}

/** Sets ``path`` ("label", "event.type", "partner", ...) of tasklet ``id``; keeps the event's fields to its type. */
export function setTaskletField(task, id, path, value) {
  const out = copy(task);
  const t = tasklet(out, id);
  if (!t) return out;
  const parts = path.split(".");
  let target = t;
  for (const p of parts.slice(0, -1)) target = target[p] ??= {};
  const last = parts[parts.length - 1];
  if (path === "id" && value !== id && value) renameRefs(out, id, value);
  target[last] = value;
  if (path === "event.type") {
    // A field of another event type is an error (core/tasks.py "event_field"): clear it with the change.
    for (const f of Object.values(EVENT_FIELDS)) if (EVENT_FIELDS[value] !== f) t.event[f] = null;
    if (value === "turning_point" && !t.event.extremum) t.event.extremum = "max";
  }
  if (path === "type" && value !== "synchronized") t.partner = null;
  return out;
}

export function addRelation(task, type, source, target) {
  const out = copy(task);
  out.relations.push({ type, source, target });
  return [out, out.relations.length - 1];
}

export function setRelationField(task, r, field, value) {
  const out = copy(task);
  out.relations[r][field] = value;
  return out;
}

export function swapRelation(task, r) {
  const out = copy(task);
  const rel = out.relations[r];
  [rel.source, rel.target] = [rel.target, rel.source];
  return out;
}

export function deleteRelation(task, r) {
  const out = copy(task);
  out.relations.splice(r, 1);
  return out;
}

export function setTaskField(task, field, value) {
  const out = copy(task);
  out[field] = value;
  return out;
}

/**
 * Which block a validation problem names, from its ``path`` (core/tasks.py Problem: "tracks[1].tasklets[2].
 * event.ref", "relations[0]", "initial_condition.left.holds", "name"): {kind: "tasklet", id, field} |
 * {kind: "track", index, field} | {kind: "relation", index, field} | {kind: "task", field}. ``field`` is the
 * rest of the path below the block, for the side panel's input.
 */
export function problemTarget(task, problem) {
  const path = problem.path || "";
  let m = /^tracks\[(\d+)\]\.tasklets\[(\d+)\](?:\.(.+))?$/.exec(path);
  if (m) {
    const t = task.tracks[+m[1]]?.tasklets[+m[2]];
    if (t) return { kind: "tasklet", id: t.id, field: m[3] || null };
  }
  m = /^tracks\[(\d+)\](?:\.(.+))?$/.exec(path);
  if (m && task.tracks[+m[1]]) return { kind: "track", index: +m[1], field: m[2] || null };
  m = /^relations\[(\d+)\](?:\.(.+))?$/.exec(path);
  if (m && task.relations[+m[1]]) return { kind: "relation", index: +m[1], field: m[2] || null };
  m = /^initial_condition\.([^.]+)(?:\.(.+))?$/.exec(path);
  if (m) {
    const index = task.tracks.findIndex((t) => t.manipulator === m[1]);
    if (index >= 0) return { kind: "track", index, field: m[2] ? `condition.${m[2]}` : "condition" };
  }
  // "no initial condition for manipulator 'x' (tracks[k])": the path is the whole map, the message the track.
  m = /^initial_condition$/.test(path) && /\(tracks\[(\d+)\]\)/.exec(problem.message || "");
  if (m && task.tracks[+m[1]]) return { kind: "track", index: +m[1], field: "condition" };
  return { kind: "task", field: path || null };
}

/** Problems grouped by the block they name: {tasklet: Map, track: Map, relation: Map, task: []}. */
export function groupProblems(task, problems) {
  const out = { tasklet: new Map(), track: new Map(), relation: new Map(), task: [] };
  for (const p of problems) {
    const where = problemTarget(task, p);
    if (where.kind === "task") {
      out.task.push({ ...p, where });
      continue;
    }
    const key = where.kind === "tasklet" ? where.id : where.index;
    const map = out[where.kind];
    if (!map.has(key)) map.set(key, []);
    map.get(key).push({ ...p, where });
  }
  return out;
}
