// The timeline's pointer interactions (thesis 5.6, fig. 5.5: a task authored by drag and drop on tracks):
// a palette item dropped on a track inserts a tasklet there, a tasklet dragged elsewhere moves (on its track or
// to another), its right edge resizes it, the handle on its top edge dragged to a tasklet of another track
// draws a relation. Plain pointer events on the document, so a mouse, a pen and a test's mouse all drive it.
//
// This module only turns gestures into calls of ``actions`` ({select, insert, move, resize, relate}); the
// view (views/tasks.js) turns those into edits of the task, with undo.
import { h } from "../dom.js";
import { indexAt, trackAt } from "./layout.js";

const SLOP = 4; // px a pointer moves before a press becomes a drag

/** Wires ``scroll`` (the element holding the timeline's svg) and ``palette``; returns the function that unwires. */
export function attachEditor({ scroll, palette, current, actions }) {
  // current() -> {svg, layout, task, readonly}: what is drawn now (the view redraws after every edit).
  let drag = null;

  const local = (event) => {
    const { svg } = current();
    const box = svg.getBoundingClientRect();
    return { x: event.clientX - box.left, y: event.clientY - box.top, inside: event.clientX >= box.left && event.clientX <= box.right && event.clientY >= box.top && event.clientY <= box.bottom };
  };

  const overlay = () => {
    const { svg } = current();
    let g = svg.querySelector("g.drag");
    if (!g) {
      g = h("g.drag");
      svg.append(g);
    }
    return g;
  };

  const dropMark = (p, except) => {
    // Where the tasklet would go: a bar between the tasklets of the track under the pointer.
    const { task, layout } = current();
    const g = overlay();
    g.querySelector(".drop")?.remove();
    const k = p.inside ? trackAt(layout, p.y) : null;
    if (k === null) return null;
    const index = indexAt(task, layout, k, p.x, except);
    const others = task.tracks[k].tasklets.filter((t) => t.id !== except).map((t) => layout.tasklets.get(t.id)).filter(Boolean);
    const geo = layout.geometry;
    const x = index === 0 ? (others[0] ? others[0].x0 - 5 : geo.header + 4) : others[index - 1].x1 + 5;
    const y = layout.tracks[k].y + 6;
    g.append(h("rect.drop", { x: x - 2, y, width: 4, height: geo.row - 12, dataset: { track: String(k), index: String(index) } }));
    return { k, index };
  };

  const end = () => {
    window.removeEventListener("pointermove", onMove);
    window.removeEventListener("pointerup", onUp);
    window.removeEventListener("keydown", onKey, true);
    drag?.ghost?.remove();
    current().svg.querySelector("g.drag")?.remove();
    document.body.classList.remove("timeline-dragging");
    drag = null;
  };

  function onMove(event) {
    if (!drag) return;
    const p = local(event);
    const moved = Math.hypot(event.clientX - drag.cx, event.clientY - drag.cy) > SLOP;
    if (!drag.active && !moved) return;
    drag.active = true;
    document.body.classList.add("timeline-dragging");
    const { layout } = current();
    if (drag.kind === "palette") {
      drag.ghost.style.transform = `translate(${event.clientX + 8}px, ${event.clientY + 8}px)`;
      drag.drop = dropMark(p, null);
    } else if (drag.kind === "move") {
      const at = layout.tasklets.get(drag.id);
      const g = overlay();
      g.querySelector(".ghost")?.remove();
      g.append(h("rect.ghost", { x: p.x - (at.x1 - at.x0) / 2, y: p.y - layout.geometry.block / 2, width: at.x1 - at.x0, height: layout.geometry.block, rx: 4 }));
      drag.drop = dropMark(p, drag.id);
    } else if (drag.kind === "resize") {
      const at = layout.tasklets.get(drag.id);
      const units = Math.max(layout.geometry.minWidth, (p.x - at.x0) / layout.scale);
      drag.units = Math.round(units * 20) / 20;
      const block = current().svg.querySelector(`[data-tasklet="${CSS.escape(drag.id)}"] rect.body`);
      block?.setAttribute("width", String(Math.max(4, drag.units * layout.scale)));
    } else if (drag.kind === "connect") {
      const g = overlay();
      g.querySelector(".rubber")?.remove();
      g.append(h("line.rubber", { x1: drag.x, y1: drag.y, x2: p.x, y2: p.y }));
    }
  }

  function onUp(event) {
    const d = drag;
    if (!d) return;
    if (d.kind === "palette" && d.active && d.drop) actions.insert(d.type, d.drop.k, d.drop.index);
    else if (d.kind === "move" && d.active && d.drop) actions.move(d.id, d.drop.k, d.drop.index);
    else if (d.kind === "resize" && d.active && d.units) actions.resize(d.id, d.units);
    else if (d.kind === "connect" && d.active) {
      end();
      const hit = document.elementFromPoint(event.clientX, event.clientY)?.closest("[data-tasklet]");
      if (hit && hit.dataset.tasklet !== d.id) actions.relate(d.id, hit.dataset.tasklet);
      return;
    }
    end();
  }

  function onKey(event) {
    if (event.key === "Escape" && drag) {
      event.stopPropagation();
      end();
    }
  }

  const begin = (event, state) => {
    drag = { ...state, cx: event.clientX, cy: event.clientY, active: false };
    window.addEventListener("pointermove", onMove);
    window.addEventListener("pointerup", onUp);
    window.addEventListener("keydown", onKey, true);
  };

  function onTimelineDown(event) {
    if (event.button !== 0 || drag) return;
    // The keys go to the timeline now (Delete, Ctrl+Z), and a field being typed in commits its change first;
    // the default action that would move the focus is prevented below, so this is done by hand.
    if (document.activeElement instanceof HTMLElement && document.activeElement !== document.body) document.activeElement.blur();
    const { readonly } = current();
    const t = event.target;
    const resize = t.closest("[data-resize]");
    const connect = t.closest("[data-connect]");
    const block = t.closest("[data-tasklet]");
    const rel = t.closest("[data-relation]");
    const track = t.closest("[data-track]");
    const p = local(event);
    if (resize && !readonly) {
      event.preventDefault();
      actions.select({ kind: "tasklet", id: resize.dataset.resize }, { redraw: false });
      begin(event, { kind: "resize", id: resize.dataset.resize });
    } else if (connect && !readonly) {
      event.preventDefault();
      begin(event, { kind: "connect", id: connect.dataset.connect, x: p.x, y: p.y });
    } else if (block) {
      event.preventDefault();
      actions.select({ kind: "tasklet", id: block.dataset.tasklet });
      if (!readonly) begin(event, { kind: "move", id: block.dataset.tasklet });
    } else if (rel) {
      actions.select({ kind: "relation", index: Number(rel.dataset.relation) });
    } else if (track && p.x < current().layout.geometry.header) {
      actions.select({ kind: "track", index: Number(track.dataset.track) });
    } else {
      actions.select(null);
    }
  }

  function onPaletteDown(event) {
    const item = event.target.closest("[data-palette-type]");
    if (!item || event.button !== 0 || drag || current().readonly) return;
    event.preventDefault();
    const ghost = h("div.palette-ghost", { class: `type-${item.dataset.paletteType}`, text: item.textContent });
    ghost.style.transform = `translate(${event.clientX + 8}px, ${event.clientY + 8}px)`;
    document.body.append(ghost);
    begin(event, { kind: "palette", type: item.dataset.paletteType, ghost });
  }

  scroll.addEventListener("pointerdown", onTimelineDown);
  palette.addEventListener("pointerdown", onPaletteDown);
  return () => {
    end();
    scroll.removeEventListener("pointerdown", onTimelineDown);
    palette.removeEventListener("pointerdown", onPaletteDown);
  };
}
