// Recordings: the trajectory store's data sets (thesis 3.4.1 "Write Data"), their streams plotted over a
// chosen time range, their annotations on the time axis, export and import, and the learning interface's
// "Get primitives" (thesis 3.4.5, fig. 3.27): the data set submitted as a demonstration of a task, its
// primitives shown per track on a timeline, or the rejection on the tasklet it names.
//
// Plots read decimated samples (GET .../samples/<stream>?max_points=, about one point per pixel; decision
// 0023) and read again at every zoom, so a zoomed plot shows the stored samples of that range.
//
// #/recordings/<id>?stream=<key>&plot=<plot> opens a data set with a plot; the view keeps the address in step
// (history.replaceState: no reload) so a plot can be linked to.
import { h, clear, ensureStyle } from "../dom.js";
import { toast } from "../toast.js";
import * as api from "../recordings/api.js";
import { createChart } from "../plot/chart.js";
import { plotsOf, seriesOf } from "../plot/series.js";
import { drawAccepted, drawRejected } from "../plot/spans.js";

export const title = "Recordings";

const COLUMNS = [
  { key: "id", label: "#", num: true },
  { key: "name", label: "name" },
  { key: "program", label: "program" },
  { key: "started", label: "started", num: true },
  { key: "duration", label: "duration", num: true },
  { key: "status", label: "status" },
];

function when(s) {
  // Generated demonstrations start at t = 0: no wall-clock time to show.
  if (!(s > 1e8)) return `t = ${Number(s).toFixed(1)} s`;
  const d = new Date(s * 1000);
  const p = (n) => String(n).padStart(2, "0");
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}`;
}

const duration = (ds) => (ds.ended === null ? null : ds.ended - ds.started);

/** A clock for a long operation: ``what… 3.2 s`` in ``el`` until stopped. */
function busyClock(el, what) {
  const t0 = performance.now();
  let extra = "";
  const tick = () => { el.textContent = `${what}${extra}… ${((performance.now() - t0) / 1000).toFixed(1)} s`; };
  tick();
  const timer = setInterval(tick, 100);
  el.classList.add("busy");
  return {
    note(text) { extra = text; tick(); },
    stop() { clearInterval(timer); el.classList.remove("busy"); return (performance.now() - t0) / 1000; },
  };
}

export async function mount(root, { path, query }) {
  ensureStyle("css/recordings.css");
  let list = [];
  let sort = { key: "id", dir: -1 };
  let selected = null; // the data set with its streams
  let notes = [];
  let plot = { stream: null, plot: null, domain: null, full: null };
  let readToken = 0;
  let abort = null;

  // --- the list of data sets ------------------------------------------------------------------------------------
  const search = h("input", { id: "ds-search", type: "search", placeholder: "search name, program, operator, status",
    autocomplete: "off" });
  const head = h("tr");
  const body = h("tbody");
  const countLine = h("p.muted.count", { id: "ds-count" });
  const importFile = h("input", { id: "import-file", type: "file", accept: ".npz,application/octet-stream" });
  const importName = h("input", { id: "import-name", placeholder: "name (default: the file's)", maxlength: 200 });
  const importBtn = h("button", { id: "import-start", type: "button", text: "Import" });
  const importBar = h("progress", { id: "import-progress", max: 1, value: 0, hidden: true });
  const importState = h("span.muted", { id: "import-state" });
  const importError = h("p.error", { id: "import-error", role: "alert" });

  const aside = h("aside.datasets", {},
    h("h2", { text: "Data sets" }),
    search,
    h("div.table-wrap", {}, h("table", { id: "datasets" }, h("thead", {}, head), body)),
    countLine,
    h("h2", { text: "Import" }),
    h("div.import", {}, importFile, importName, h("div.row", {}, importBtn, importBar, importState), importError));

  // --- the selected data set ------------------------------------------------------------------------------------
  const detail = h("section.detail", { id: "dataset" });
  root.append(h("div.recordings", {}, aside, detail));

  const renderHead = () => clear(head, ...COLUMNS.map((c) => h("th", {
    class: c.num ? "num sortable" : "sortable", dataset: { sort: c.key },
    "aria-sort": sort.key === c.key ? (sort.dir > 0 ? "ascending" : "descending") : "none",
    on: { click: () => { sort = { key: c.key, dir: sort.key === c.key ? -sort.dir : 1 }; renderList(); } },
  }, c.label, sort.key === c.key ? (sort.dir > 0 ? " ▲" : " ▼") : "")));

  const renderList = () => {
    renderHead();
    const q = search.value.trim().toLowerCase();
    const rows = list.filter((d) => !q || [d.name, d.program, d.operator, d.status, String(d.id)]
      .some((x) => String(x).toLowerCase().includes(q)));
    const value = (d) => (sort.key === "duration" ? duration(d) ?? -1 : d[sort.key]);
    rows.sort((a, b) => {
      const va = value(a);
      const vb = value(b);
      if (typeof va === "number") return (va - vb) * sort.dir;
      const [sa, sb] = [String(va).toLowerCase(), String(vb).toLowerCase()];
      return (sa < sb ? -1 : sa > sb ? 1 : 0) * sort.dir;
    });
    clear(body, ...rows.map((d) => h("tr", {
      dataset: { dataset: String(d.id) }, class: selected?.id === d.id ? "current" : "",
      on: { click: () => open(d.id) },
    },
    h("td.num", { text: String(d.id) }),
    h("td.name", { text: d.name }),
    h("td", { text: d.program }),
    h("td.num.when", { text: d.started > 1e8 ? when(d.started).replace(" ", "\n") : when(d.started) }),
    h("td.num", { text: duration(d) === null ? "—" : `${duration(d).toFixed(1)} s` }),
    h("td", { class: `status ${d.status}`, text: d.status }))));
    countLine.textContent = `${rows.length} of ${list.length} data sets`;
  };
  search.addEventListener("input", renderList);

  const reload = async () => {
    list = (await api.datasets()).data;
    renderList();
  };

  const address = () => {
    if (!selected) return history.replaceState(null, "", "#/recordings");
    const q = new URLSearchParams();
    if (plot.stream) q.set("stream", plot.stream);
    if (plot.plot) q.set("plot", plot.plot);
    history.replaceState(null, "", `#/recordings/${selected.id}${q.size ? `?${q}` : ""}`);
  };

  // --- one data set ---------------------------------------------------------------------------------------------
  async function open(id, want = {}) {
    try {
      selected = await api.dataset(id);
      notes = await api.annotations(id);
    } catch (exc) {
      selected = null;
      clear(detail, h("p.error", { text: `data set ${id}: ${exc.message}` }));
      renderList();
      return;
    }
    renderList();
    renderDetail();
    const keys = selected.streams.map((st) => st.key);
    const first = want.stream && keys.includes(want.stream) ? want.stream
      : keys.find((k) => k.endsWith(".measured_js")) || keys.find((k) => k.endsWith(".measured_cp")) || keys[0];
    if (first) await choose(first, want.plot);
    else address();
  }

  const chartBox = h("div.chart-box", { id: "plot" });
  const streamSelect = h("select", { id: "plot-stream" });
  const plotSelect = h("select", { id: "plot-kind" });
  const fromInput = h("input", { id: "plot-t0", inputmode: "decimal", size: 9 });
  const toInput = h("input", { id: "plot-t1", inputmode: "decimal", size: 9 });
  const rangeError = h("span.error", { id: "plot-error", role: "alert" });
  const readState = h("span.muted", { id: "plot-state" });
  const csvLink = h("a.button", { id: "export-csv", text: "Export stream (CSV)" });
  const chart = createChart(chartBox, {
    onZoom: (a, b) => { plot.domain = [a, b]; read(); },
    onReset: () => { plot.domain = plot.full; read(); },
  });

  function renderDetail() {
    const ds = selected;
    const origin = ds.started;
    const del = h("button.danger", { id: "ds-delete", type: "button", text: "Delete" });
    let armed = null;
    del.addEventListener("click", async () => {
      // Two presses, not a browser dialog: a data set is gone for good.
      if (!armed) {
        del.textContent = `Delete “${ds.name}” for good?`;
        armed = setTimeout(() => { del.textContent = "Delete"; armed = null; }, 4000);
        return;
      }
      clearTimeout(armed);
      try {
        await api.remove(ds.id);
        toast(`data set ${ds.name} (#${ds.id}) deleted`, "info");
        // Gone from the list at once: the service answered 204, whatever a list read just after it sees.
        list = list.filter((d) => d.id !== ds.id);
        selected = null;
        clear(detail, h("p.muted", { text: "choose a data set" }));
        address();
        renderList();
      } catch (exc) {
        toast(`delete: ${exc.message}`);
        del.textContent = "Delete";
        armed = null;
      }
    });
    const streams = h("tbody", {}, ds.streams.map((st) => h("tr", {
      dataset: { stream: st.key }, on: { click: () => choose(st.key) },
    },
    h("td.key", { text: st.key }),
    h("td", { text: st.columns.join(" ") }),
    h("td.num", { text: String(st.count) }),
    h("td.num", { text: st.t_first === null ? "—" : (st.t_first - origin).toFixed(3) }),
    h("td.num", { text: st.t_last === null ? "—" : (st.t_last - origin).toFixed(3) }))));
    streamSelect.replaceChildren(...ds.streams.map((st) => h("option", { value: st.key, text: st.key })));
    const longNotes = ds.notes.length > 160;
    clear(detail,
      h("div.ds-head", {},
        h("h2", { id: "ds-title" }, `${ds.name} `, h("span.muted", { text: `#${ds.id}` })),
        h("p.meta", {},
          h("span", { text: `program ${ds.program || "—"}` }), h("span", { text: `operator ${ds.operator || "—"}` }),
          h("span", { text: `cell ${ds.cell || "—"}` }), h("span", { class: `status ${ds.status}`, text: ds.status }),
          h("span", { text: `started ${when(ds.started)}` }),
          h("span", { text: duration(ds) === null ? "not ended" : `${duration(ds).toFixed(2)} s` })),
        ds.notes ? (longNotes
          ? h("details.notes", {}, h("summary", { text: `notes (${ds.notes.length} characters)` }), h("pre", { text: ds.notes }))
          : h("p.notes", { text: ds.notes })) : null,
        h("div.actions", {},
          h("a.button", { id: "export-npz", href: api.exportUrl(ds.id), download: `dataset-${ds.id}.npz`, text: "Export (NPZ)" }),
          csvLink, del)),
      h("h3", { text: `Streams (${ds.streams.length})` }),
      h("table.streams", { id: "streams" },
        h("thead", {}, h("tr", {}, ["stream", "columns", "samples", "from, s", "to, s"].map((t, i) =>
          h("th", { class: i >= 2 ? "num" : "", text: t })))),
        streams),
      h("h3", { text: "Plot" }),
      h("div.plot-controls", {},
        h("label", {}, "stream ", streamSelect),
        h("label", {}, "plot ", plotSelect),
        h("label", {}, "from ", fromInput, " s"),
        h("label", {}, "to ", toInput, " s"),
        h("button", { id: "plot-apply", type: "button", text: "Show range", on: { click: applyRange } }),
        h("button", { id: "plot-whole", type: "button", text: "Whole stream",
          on: { click: () => { plot.domain = plot.full; read(); } } }),
        rangeError),
      chartBox,
      h("p.hint.muted", {}, readState, " · drag across the plot to zoom, double-click for the whole stream"),
      h("h3", { text: `Annotations (${notes.length})` }),
      notes.length
        ? h("table.annotations", { id: "annotations" },
          h("thead", {}, h("tr", {}, ["t, s", "code", "label"].map((t) => h("th", { text: t })))),
          h("tbody", {}, notes.map((a) => h("tr", { dataset: { t: String(a.t) } },
            h("td.num", { text: (a.t - origin).toFixed(3) }), h("td.num", { text: String(a.code) }), h("td", { text: a.label })))))
        : h("p.muted", { text: "no annotations" }),
      primitivesPanel());
  }

  streamSelect.addEventListener("change", () => choose(streamSelect.value));
  plotSelect.addEventListener("change", () => { plot.plot = plotSelect.value; address(); read(); });
  for (const input of [fromInput, toInput]) input.addEventListener("keydown", (e) => { if (e.key === "Enter") applyRange(); });

  function applyRange() {
    rangeError.textContent = "";
    for (const el of [fromInput, toInput]) el.classList.remove("invalid");
    const origin = selected.started;
    const parse = (el, name) => {
      const v = Number(el.value.trim());
      if (el.value.trim() === "" || !Number.isFinite(v)) {
        el.classList.add("invalid");
        throw new Error(`${name}: expected a number of seconds, got "${el.value}"`);
      }
      return v + origin;
    };
    try {
      const a = parse(fromInput, "from");
      const b = parse(toInput, "to");
      if (!(b > a)) {
        toInput.classList.add("invalid");
        throw new Error(`to: must be later than from (${fromInput.value} s)`);
      }
      plot.domain = [a, b];
      read();
    } catch (exc) {
      rangeError.textContent = exc.message;
    }
  }

  async function choose(key, plotId) {
    const st = selected.streams.find((x) => x.key === key);
    if (!st) return;
    const plots = plotsOf(st);
    plot = { stream: key, plot: plots.find((p) => p.id === plotId)?.id || plots[0]?.id, full: [st.t_first, st.t_last] };
    plot.domain = plot.full;
    streamSelect.value = key;
    plotSelect.replaceChildren(...plots.map((p) => h("option", { value: p.id, text: `${p.label} (${p.unit || "—"})` })));
    plotSelect.value = plot.plot;
    csvLink.href = api.csvUrl(selected.id, key);
    csvLink.setAttribute("download", `dataset-${selected.id}-${key}.csv`);
    for (const tr of detail.querySelectorAll("#streams tr")) tr.classList.toggle("current", tr.dataset.stream === key);
    address();
    await read();
  }

  async function read() {
    const st = selected?.streams.find((x) => x.key === plot.stream);
    if (!st || st.t_first === null) {
      readState.textContent = "the stream holds no samples";
      return;
    }
    const spec = plotsOf(st).find((p) => p.id === plot.plot);
    const mine = ++readToken;
    if (abort) abort.abort();
    abort = new AbortController();
    const [t0, t1] = plot.domain;
    const origin = selected.started;
    fromInput.value = (t0 - origin).toFixed(3);
    toInput.value = (t1 - origin).toFixed(3);
    rangeError.textContent = "";
    // About one point per pixel; a derivative needs evenly taken samples, not each bucket's extremes.
    const maxPoints = Math.max(200, Math.round(chartBox.clientWidth || 1000));
    const mode = spec.derive === "velocity" ? "stride" : "minmax";
    readState.textContent = "reading…";
    let answer;
    try {
      answer = await api.samples(selected.id, st.key, { t0, t1, maxPoints, mode, signal: abort.signal });
    } catch (exc) {
      if (exc.name === "AbortError") return;
      readState.textContent = "";
      rangeError.textContent = `samples: ${exc.message}${exc.field ? ` (field ${exc.field})` : ""}`;
      return;
    }
    if (mine !== readToken) return;
    chart.draw({ t: answer.t, series: seriesOf(spec, answer), origin, domain: [t0, t1], annotations: notes, unit: spec.unit });
    chartBox.dataset.count = String(answer.count);
    chartBox.dataset.total = String(answer.total);
    readState.textContent = answer.count < answer.total
      ? `${answer.count} points of ${answer.total} samples (decimated, ${mode})`
      : `${answer.count} samples (all of the range)`;
  }

  // --- Get primitives -------------------------------------------------------------------------------------------
  let taskList = [];
  function primitivesPanel() {
    const taskSelect = h("select", { id: "prim-task" }, taskList.map((t) => h("option", {
      value: String(t.id), text: `${t.name}${t.builtin ? " (built-in)" : ""} #${t.id}` })));
    const knot = taskList.find((t) => t.builtin === "knot");
    if (knot) taskSelect.value = String(knot.id);
    const onlyRange = h("input", { id: "prim-range", type: "checkbox" });
    const go = h("button.primary", { id: "prim-start", type: "button", text: "Get primitives", disabled: !taskList.length });
    const state = h("span.muted", { id: "prim-state" });
    const out = h("div.prim-result", { id: "primitives" });
    go.addEventListener("click", async () => {
      const ds = selected;
      const taskId = Number(taskSelect.value);
      const body = { task_id: taskId, dataset_id: ds.id };
      if (onlyRange.checked && plot.domain) [body.t_start, body.t_end] = plot.domain;
      go.disabled = true;
      clear(out);
      // The service answers once the pipeline has run; it reports no progress on the way, so the clock runs.
      const clock = busyClock(state, "running the pipeline: events, smoothing, decomposition, features");
      try {
        const [task, result] = await Promise.all([api.task(taskId), api.submitDemonstration(body)]);
        const secs = clock.stop();
        showResult(out, task, result, ds, secs);
        state.textContent = result.rejected ? `rejected after ${secs.toFixed(1)} s` : `done in ${secs.toFixed(1)} s`;
      } catch (exc) {
        clock.stop();
        state.textContent = "";
        out.append(h("p.error", { text: `Get primitives: ${exc.message}${exc.field ? ` (field ${exc.field})` : ""}` }));
      } finally {
        go.disabled = false;
      }
    });
    return h("section.primitives", {},
      h("h3", { text: "Get primitives" }),
      h("p.muted", { text: "submit this data set as a demonstration of a task: it is validated against the task and decomposed into primitives (thesis 3.4.5)" }),
      h("div.plot-controls", {},
        h("label", {}, "task ", taskSelect),
        h("label", {}, onlyRange, " only the plotted time range"),
        go, state),
      out);
  }

  function showResult(out, task, result, ds, secs) {
    const width = Math.max(600, out.clientWidth || 900);
    const editor = h("a", { href: `#/tasks/${task.id}`, text: `open “${task.name}” in the task editor` });
    if (result.rejected) {
      const id = result.demonstration_id;
      out.dataset.demonstration = String(id);
      out.dataset.status = "rejected";
      out.append(
        h("div.rejection", { role: "alert" },
          h("strong", { text: `rejected: tasklet ${result.field}` }),
          h("p", { id: "prim-reason", text: result.message }),
          h("p.muted", { text: `reason ${result.details?.reason ?? "—"} · demonstration #${id} stored as rejected · ${secs.toFixed(1)} s · ` }, editor)),
        drawRejected(task, result, { width }));
      return;
    }
    out.dataset.demonstration = String(result.id);
    out.dataset.status = result.status;
    out.append(
      h("p.accepted", {},
        h("strong", { text: `accepted: ${result.primitives.length} primitives` }),
        ` · demonstration #${result.id} · ${result.events.length} events · ${secs.toFixed(1)} s · `, editor),
      drawAccepted(task, result, { width, origin: ds.started }),
      h("table.prims", {},
        h("thead", {}, h("tr", {}, ["tasklet", "track", "type", "from, s", "to, s", "duration, s", "ended by"].map((t) => h("th", { text: t })))),
        h("tbody", {}, result.primitives.map((p) => h("tr", { dataset: { tasklet: p.tasklet } },
          h("td", { text: p.tasklet }), h("td", { text: p.track }), h("td", { text: p.type }),
          h("td.num", { text: (p.t_start - ds.started).toFixed(3) }), h("td.num", { text: (p.t_end - ds.started).toFixed(3) }),
          h("td.num", { text: p.duration.toFixed(3) }), h("td", { text: p.event?.kind ?? "—" }))))));
  }

  // --- import ---------------------------------------------------------------------------------------------------
  importBtn.addEventListener("click", async () => {
    importError.textContent = "";
    importFile.classList.remove("invalid");
    const file = importFile.files[0];
    if (!file) {
      importFile.classList.add("invalid");
      importError.textContent = "file: choose an NPZ export to import";
      return;
    }
    importBtn.disabled = true;
    importBar.hidden = false;
    importBar.value = 0;
    const clock = busyClock(importState, "uploading");
    try {
      const ds = await api.importNpz(file, {
        name: importName.value.trim(),
        onProgress: (sent, total) => {
          importBar.value = total ? sent / total : 0;
          clock.note(` ${(sent / 1e6).toFixed(1)} of ${(total / 1e6).toFixed(1)} MB`);
        },
        onUploaded: () => clock.note(": uploaded; the service writes the samples"),
      });
      const secs = clock.stop();
      importState.textContent = `imported ${ds.name} (#${ds.id}) in ${secs.toFixed(1)} s`;
      importFile.value = "";
      importName.value = "";
      await reload();
      await open(ds.id);
    } catch (exc) {
      clock.stop();
      importState.textContent = "";
      importError.textContent = `import refused: ${exc.message}${exc.field ? ` (field ${exc.field})` : ""}`;
    } finally {
      importBtn.disabled = false;
      importBar.hidden = true;
    }
  });

  // --- start ----------------------------------------------------------------------------------------------------
  clear(detail, h("p.muted", { text: "choose a data set" }));
  [taskList] = await Promise.all([api.tasks().catch((exc) => { toast(`tasks: ${exc.message}`); return []; }), reload()]);
  if (path[0]) await open(Number(path[0]), { stream: query.get("stream"), plot: query.get("plot") });
  const resize = () => { if (selected && plot.stream) read(); };
  let resizeTimer = null;
  const onResize = () => { clearTimeout(resizeTimer); resizeTimer = setTimeout(resize, 200); };
  window.addEventListener("resize", onResize);
  return () => {
    window.removeEventListener("resize", onResize);
    if (abort) abort.abort();
  };
}
