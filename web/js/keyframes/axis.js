// The key-frame editor's time axis (thesis 3.4.4: key-frames met at exact times), in SVG: one row per arm, each
// key-frame a marker that a drag re-times (snapped to 10 ms, never past its neighbours: model.dragTime), and a
// plan's violations as red marks at their sample time on their arm's row, the message on hover (<title>).
//
//   drawAxis(container, traj, {violations, onRetime(arm, index, time), cursor}) -> {setCursor(t)}
//
// Plain pointer events on the window during a drag (as timeline/editor.js), so a mouse, a pen and a test's
// mouse all drive it; the drop calls ``onRetime`` once, with the new time, and only when it changed.
import { h, clear } from "../dom.js";
import { dragTime, duration } from "./model.js";

const ROW = 34;
const LEFT = 120;
const RIGHT = 24;
const TOP = 22;
const SLOP = 3; // px a pointer moves before a press becomes a drag

function tickStep(span) {
  for (const s of [0.1, 0.2, 0.5, 1, 2, 5, 10]) if (span / s <= 14) return s;
  return 20;
}

export function drawAxis(container, traj, { violations = [], onRetime = () => {}, cursor = null } = {}) {
  const width = Math.max(container.clientWidth || 0, 600);
  const span = Math.max(duration(traj) * 1.1, 1);
  const height = TOP + ROW * Math.max(traj.tracks.length, 1) + 8;
  const x = (t) => LEFT + (t / span) * (width - LEFT - RIGHT);
  const timeAt = (px) => ((px - LEFT) / (width - LEFT - RIGHT)) * span;
  const svg = h("svg.kf-axis", { width, height, viewBox: `0 0 ${width} ${height}`, role: "img", "aria-label": "time axis" });

  const step = tickStep(span);
  for (let t = 0; t <= span + 1e-9; t += step) {
    const tx = x(t);
    svg.append(h("line.tick", { x1: tx, x2: tx, y1: TOP - 4, y2: height - 8 }),
      h("text.tick-label", { x: tx, y: TOP - 8, "text-anchor": "middle", text: `${+t.toFixed(2)} s` }));
  }
  traj.tracks.forEach((track, row) => {
    const y = TOP + ROW * row + ROW / 2;
    svg.append(h("text.arm-label", { x: 8, y: y + 4, text: `${track.arm} · ${track.space}` }),
      h("line.row", { x1: LEFT, x2: width - RIGHT, y1: y, y2: y }));
    for (const v of violations.filter((w) => w.arm === track.arm)) {
      svg.append(h("g.violation", { dataset: { arm: v.arm, time: String(v.time), check: v.check } },
        h("title", { text: `${v.arm} ${v.check} at ${v.time.toFixed(3)} s: ${v.message}` }),
        h("rect", { x: x(v.time) - 3, y: y - ROW / 2 + 3, width: 6, height: ROW - 6 })));
    }
    track.keyframes.forEach((kf, index) => {
      const label = h("text.kf-time", { x: x(kf.time), y: y + ROW / 2 - 1, "text-anchor": "middle", text: kf.time.toFixed(2) });
      const marker = h("g.marker", { tabindex: "0", dataset: { arm: track.arm, index: String(index), time: String(kf.time) },
        transform: `translate(${x(kf.time)},${y})` },
      h("title", { text: `${track.arm} key-frame ${index} at ${kf.time} s (drag to re-time)` }),
      h("path", { d: "M0,-8 L7,0 L0,8 L-7,0 Z" }));
      marker.addEventListener("pointerdown", (event) => startDrag(event, track, index, marker, label));
      svg.append(label, marker);
    });
  });
  const cursorLine = h("line.cursor", { x1: 0, x2: 0, y1: TOP - 4, y2: height - 8, visibility: "hidden" });
  svg.append(cursorLine);
  function setCursor(t) {
    if (t === null || t === undefined) {
      cursorLine.setAttribute("visibility", "hidden");
      return;
    }
    cursorLine.setAttribute("visibility", "visible");
    cursorLine.setAttribute("x1", x(t));
    cursorLine.setAttribute("x2", x(t));
  }
  setCursor(cursor);

  function startDrag(event, track, index, marker, label) {
    if (event.button !== 0) return;
    event.preventDefault();
    const origin = track.keyframes[index].time;
    const box = svg.getBoundingClientRect();
    const cx = event.clientX;
    let active = false;
    let t = origin;
    const onMove = (e) => {
      if (!active && Math.abs(e.clientX - cx) <= SLOP) return;
      active = true;
      t = dragTime(track.keyframes, index, timeAt(e.clientX - box.left));
      marker.setAttribute("transform", `translate(${x(t)},${TOP + ROW * traj.tracks.indexOf(track) + ROW / 2})`);
      marker.classList.add("dragging");
      label.setAttribute("x", x(t));
      label.textContent = t.toFixed(2);
    };
    const onUp = () => {
      window.removeEventListener("pointermove", onMove);
      window.removeEventListener("pointerup", onUp);
      marker.classList.remove("dragging");
      if (active && Math.abs(t - origin) > 1e-9) onRetime(track.arm, index, t);
    };
    window.addEventListener("pointermove", onMove);
    window.addEventListener("pointerup", onUp);
  }

  clear(container, svg);
  return { setCursor };
}
