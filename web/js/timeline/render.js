// Drawing a task pattern as tracks of tasklets on a timeline (thesis 5.6, fig. 5.5), in SVG.
//
// For other views: draw a task read-only, with a demonstration's primitives as spans:
//
//   renderTaskTimeline(container, task, {spans, problems, onSelect}) -> {svg, update(task, options)}
//
//   container  an element; its content is replaced by the drawing
//   task       a task as GET /api/skill_learning/tasks/<id> answers it (name, tracks, relations, ...)
//   spans      optional: [{tasklet, t_start, t_end}, ...] in s, e.g. the `primitives` of a demonstration
//              (POST /api/skill_learning/demonstrations); the x axis is then time in s and each tasklet is
//              drawn over its span; tasklets without a span are listed under the drawing ("no primitive")
//   problems   optional: [{tasklets: [id], message}] or the service's validation problems ({path, message});
//              each is drawn on the block it names, e.g. a rejection's reason on its tasklet
//              ({tasklets: [body.field], message: body.message})
//   onSelect   optional: called with {kind: "tasklet", id} when a tasklet is clicked
//
// It loads the drawing's stylesheet (css/tasks.css) itself. Without spans, x is the task's order
// (timeline/layout.js). The editor (views/tasks.js) draws with
// ``drawTimeline`` below, the same drawing with selection and its handles.
import { h, clear, ensureStyle } from "../dom.js";
import { GEOMETRY, layoutTask } from "./layout.js";
import { groupProblems } from "./model.js";

export const TYPE_LABELS = {
  linear: "linear",
  "2d": "2-D",
  force: "force",
  synchronized: "synchronized",
};

export const RELATION_SYMBOLS = { precedence: "<", synchronization: "=", exclusion: "≠" };

/** The short text under a delimiting event's marker. */
export function eventText(ev) {
  if (!ev) return "";
  switch (ev.type) {
    case "movement_cluster": return "cluster";
    case "gripper_closed": return "closes";
    case "gripper_opened": return "opens";
    case "turning_point": return `turn ${ev.extremum ?? "?"}`;
    case "force_threshold": return `F ≥ ${ev.threshold_n ?? "?"} N`;
    case "synced": return `⇄ ${ev.ref ?? "?"}`;
    default: return ev.type;
  }
}

function fit(text, px) {
  const n = Math.max(0, Math.floor(px / 6.6));
  return text.length <= n ? text : `${text.slice(0, Math.max(0, n - 1))}…`;
}

/** "right.1 · 2-D" where it fits; the id alone in a narrow block (the colour says the type). */
function idText(t, px) {
  const full = `${t.id} · ${TYPE_LABELS[t.type] ?? t.type}`;
  return fit(full, px) === full ? full : fit(t.id, px);
}

function problemTitle(list) {
  return list.map((p) => p.message).join("\n");
}

/**
 * The timeline of ``task`` as an <svg>: {svg, layout}.
 * options: widths, spans, problems (grouped by model.groupProblems), selected ({kind, id|index}), editable,
 * zoom (a factor on the px per unit of width).
 */
export function drawTimeline(task, { widths = {}, spans = null, problems = null, selected = null, editable = false, zoom = 1 } = {}) {
  const layout = layoutTask(task, { widths, spans, geometry: { ...GEOMETRY, unit: GEOMETRY.unit * zoom } });
  const g = layout.geometry;
  const groups = problems || { tasklet: new Map(), track: new Map(), relation: new Map(), task: [] };
  const svg = h("svg.timeline", {
    width: layout.width, height: layout.height, viewBox: `0 0 ${layout.width} ${layout.height}`,
    role: "img", "aria-label": `timeline of ${task.name}`,
  });
  svg.append(h("defs", {},
    marker("arrow", "#3b4a57"), marker("arrow-bad", "#b3261e"), marker("arrow-sel", "#1f5f99")));
  svg.append(axis(layout, spans));

  const tracks = h("g.tracks");
  task.tracks.forEach((track, k) => {
    const y = layout.tracks[k].y;
    const bad = groups.track.get(k);
    const sel = selected?.kind === "track" && selected.index === k;
    const cond = task.initial_condition?.[track.manipulator];
    tracks.append(h("g.track", {
      class: [bad ? "has-problem" : "", sel ? "selected" : "", `role-${track.role}`].filter(Boolean).join(" "),
      dataset: { track: String(k), manipulator: track.manipulator, problems: bad ? String(bad.length) : "0" },
    },
    h("rect.lane", { x: 0, y, width: layout.width, height: g.row }),
    h("rect.head", { x: 0, y, width: g.header - 8, height: g.row }),
    h("text.head-name", { x: 10, y: y + 22, text: track.manipulator }),
    h("text.head-role", { x: 10, y: y + 38, text: `${track.role}${track.pre_programmed ? " · pre-programmed" : ""}` }),
    h("text.head-cond", { x: 10, y: y + 53, text: cond ? `gripper ${cond.gripper}${cond.holds ? ` · ${cond.holds}` : ""}` : "no initial condition" }),
    bad ? badge(g.header - 22, y + 8, bad) : null));
  });
  svg.append(tracks);

  const links = h("g.links");
  const blocks = h("g.blocks");
  for (const [k, track] of task.tracks.entries()) {
    for (const t of track.tasklets) {
      const at = layout.tasklets.get(t.id);
      if (!at || at.k !== k) continue;
      blocks.append(taskletBlock(t, at, groups.tasklet.get(t.id), selected, editable, g));
      // The delimiting event between this tasklet and the next (thesis 5.6): a marker on the boundary.
      const ex = at.x1 + (g.gap * layout.scale) / 2 * (spans ? 0 : 1);
      blocks.append(h("g.event", { dataset: { eventOf: t.id, type: t.event?.type ?? "" } },
        h("line", { x1: ex, y1: at.y - 3, x2: ex, y2: at.y + g.block + 3 }),
        h("path", { d: `M${ex} ${at.y + g.block / 2 - 6} l4 6 l-4 6 l-4 -6 z` }),
        h("text", { x: ex, y: at.y + g.block + 14, "text-anchor": "middle", text: eventText(t.event) }),
        h("title", { text: `${t.id} ends at: ${t.event?.type ?? "?"}` })));
      if (t.type === "synchronized" && t.partner && layout.tasklets.has(t.partner)) {
        const p = layout.tasklets.get(t.partner);
        links.append(h("line.binding", {
          x1: (at.x0 + at.x1) / 2, y1: at.y + g.block / 2, x2: (p.x0 + p.x1) / 2, y2: p.y + g.block / 2,
          dataset: { binding: t.id },
        }));
      }
      if (t.event?.type === "synced" && t.event.ref && layout.tasklets.has(t.event.ref)) {
        const r = layout.tasklets.get(t.event.ref);
        links.append(h("line.synced-link", { x1: at.x1, y1: at.y + g.block / 2, x2: r.x1, y2: r.y + g.block / 2 }));
      }
    }
  }
  svg.append(links);
  svg.append(blocks);

  const rels = h("g.relations");
  task.relations.forEach((rel, r) => {
    const a = layout.tasklets.get(rel.source);
    const b = layout.tasklets.get(rel.target);
    if (!a || !b) return;
    const bad = groups.relation.get(r);
    const sel = selected?.kind === "relation" && selected.index === r;
    rels.append(relationConnector(rel, r, a, b, bad, sel, g));
  });
  svg.append(rels);
  return { svg, layout };
}

function marker(id, color) {
  return h("marker", { id, viewBox: "0 0 10 10", refX: 9, refY: 5, markerWidth: 7, markerHeight: 7, orient: "auto-start-reverse" },
    h("path", { d: "M0 0 L10 5 L0 10 z", fill: color }));
}

function axis(layout, spans) {
  const g = layout.geometry;
  const out = h("g.axis");
  if (spans) {
    const step = niceStep(100 / layout.scale);
    for (let t = 0; g.header + t * layout.scale < layout.width - 20; t += step) {
      const x = g.header + t * layout.scale;
      out.append(h("line", { x1: x, y1: g.top - 6, x2: x, y2: layout.height }),
        h("text", { x: x + 3, y: g.top - 10, text: `${(layout.origin + t).toFixed(step < 1 ? 1 : 0)} s` }));
    }
  } else {
    out.append(h("text", { x: g.header, y: g.top - 10, text: "order of the task (eq. 5.4): related tasklets aligned; widths are the editor's" }));
  }
  return out;
}

function niceStep(raw) {
  const p = 10 ** Math.floor(Math.log10(raw));
  for (const m of [1, 2, 5, 10]) if (m * p >= raw) return m * p;
  return 10 * p;
}

function badge(x, y, list) {
  return h("g.badge", {},
    h("circle", { cx: x + 7, cy: y + 7, r: 8 }),
    h("text", { x: x + 7, y: y + 11, "text-anchor": "middle", text: String(list.length) }),
    h("title", { text: problemTitle(list) }));
}

function taskletBlock(t, at, bad, selected, editable, g) {
  const w = Math.max(at.x1 - at.x0, 4);
  const sel = selected?.kind === "tasklet" && selected.id === t.id;
  const cls = [`type-${t.type}`, bad ? "has-problem" : "", sel ? "selected" : ""].filter(Boolean).join(" ");
  const el = h("g.tasklet", { class: cls, dataset: { tasklet: t.id, type: t.type, problems: bad ? String(bad.length) : "0" } },
    h("rect.body", { x: at.x0, y: at.y, width: w, height: g.block, rx: 4 }),
    h("text.id", { x: at.x0 + 6, y: at.y + 14, text: idText(t, w - 10) }),
    h("text.label", { x: at.x0 + 6, y: at.y + 28, text: fit(t.label || "—", w - 10) }),
    h("title", { text: `${t.id} (${t.type})${t.label ? `: ${t.label}` : ""}${bad ? `\n\n${problemTitle(bad)}` : ""}` }));
  if (bad) el.append(badge(at.x1 - 20, at.y - 10, bad));
  if (editable) {
    el.append(
      h("rect.resize", { x: at.x1 - 6, y: at.y, width: 8, height: g.block, dataset: { resize: t.id } }),
      h("circle.connect", { cx: (at.x0 + at.x1) / 2, cy: at.y, r: 5, dataset: { connect: t.id } },
        h("title", { text: "drag to another track's tasklet: a relation" })));
  }
  return el;
}

function relationConnector(rel, r, a, b, bad, sel, g) {
  // Precedence runs from the end of its source to the start of its target; = and ≠ join the blocks' middles.
  const down = b.y > a.y;
  const ya = down ? a.y + g.block : a.y;
  const yb = down ? b.y : b.y + g.block;
  const [xa, xb] = rel.type === "precedence" ? [a.x1 - 4, b.x0 + 4] : [(a.x0 + a.x1) / 2 + 8, (b.x0 + b.x1) / 2 + 8];
  const my = (ya + yb) / 2;
  const d = `M${xa} ${ya} C${xa} ${my} ${xb} ${my} ${xb} ${yb}`;
  const cls = [`rel-${rel.type}`, bad ? "has-problem" : "", sel ? "selected" : ""].filter(Boolean).join(" ");
  const arrow = rel.type === "precedence" ? `url(#${bad ? "arrow-bad" : sel ? "arrow-sel" : "arrow"})` : null;
  const mx = (xa + xb) / 2;
  return h("g.relation", { class: cls, dataset: { relation: String(r), type: rel.type, source: rel.source, target: rel.target, problems: bad ? String(bad.length) : "0" } },
    h("path.hit", { d }),
    h("path.line", { d, "marker-end": arrow }),
    h("circle.sym", { cx: mx, cy: my, r: 8 }),
    h("text.sym", { x: mx, y: my + 4, "text-anchor": "middle", text: RELATION_SYMBOLS[rel.type] ?? "?" }),
    bad ? badge(mx + 8, my - 18, bad) : null,
    h("title", { text: `${rel.source} ${RELATION_SYMBOLS[rel.type] ?? rel.type} ${rel.target} (${rel.type})${bad ? `\n\n${problemTitle(bad)}` : ""}` }));
}

function normalizeProblems(task, problems) {
  // Either the service's problems ({path, message}) or marks naming tasklets ({tasklets: [id], message}).
  const withPath = problems.filter((p) => p.path);
  const groups = groupProblems(task, withPath);
  for (const p of problems) {
    if (p.path) continue;
    for (const id of p.tasklets || []) {
      if (!groups.tasklet.has(id)) groups.tasklet.set(id, []);
      groups.tasklet.get(id).push(p);
    }
  }
  return groups;
}

/** See the module header. */
export function renderTaskTimeline(container, task, options = {}) {
  ensureStyle("css/tasks.css"); // the drawing's styles, in whichever view draws it
  const draw = (t, opts) => {
    const problems = opts.problems ? normalizeProblems(t, opts.problems) : null;
    const { svg, layout } = drawTimeline(t, { spans: opts.spans || null, problems });
    const missing = opts.spans ? t.tracks.flatMap((tr) => tr.tasklets.map((x) => x.id)).filter((id) => !layout.tasklets.has(id)) : [];
    clear(container,
      h("div.timeline-scroll.readonly", {}, svg),
      missing.length ? h("p.muted.timeline-missing", { text: `no primitive: ${missing.join(", ")}` }) : null);
    if (opts.onSelect) {
      svg.addEventListener("click", (event) => {
        const el = event.target.closest("[data-tasklet]");
        if (el) opts.onSelect({ kind: "tasklet", id: el.dataset.tasklet });
      });
    }
    return svg;
  };
  const handle = { svg: draw(task, options) };
  handle.update = (t, opts = options) => { handle.svg = draw(t, opts); };
  return handle;
}
