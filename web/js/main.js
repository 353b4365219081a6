// The workbench's shell: the navigation, one view at a time in <main id="view">, chosen by the URL's hash
// (#/status, #/tasks/<id>, ...), so a view can be linked to and survives a reload.
//
// A view module exports ``title`` and ``mount(root, params)``; mount returns a function that the shell calls
// when the view is left (closing its sockets and timers). ``params`` are the hash's path segments after the
// view's name and its query ("#/tasks/knot?copy=1" gives {path: ["knot"], query: URLSearchParams}).
import { h, clear } from "./dom.js";
import { toast } from "./toast.js";

const ROUTES = {
  status: () => import("./views/status.js"),
  cell: () => import("./views/cell.js"),
  arms: () => import("./views/arms.js"),
  online: () => import("./views/online.js"),
  tasks: () => import("./views/tasks.js"),
  recordings: () => import("./views/recordings.js"),
  keyframes: () => import("./views/keyframes.js"),
  skills: () => import("./views/skills.js"),
};
const DEFAULT = "status";

let unmount = null;
let token = 0;

function parse() {
  const [pathPart, queryPart = ""] = location.hash.replace(/^#\/?/, "").split("?");
  const [name, ...path] = pathPart.split("/").filter(Boolean).map(decodeURIComponent);
  return { name: name || DEFAULT, path, query: new URLSearchParams(queryPart) };
}

function renderNav(modules, current) {
  const nav = document.getElementById("nav");
  clear(nav, ...Object.keys(ROUTES).map((name) =>
    h("a", { href: `#/${name}`, class: name === current ? "current" : "", "aria-current": name === current ? "page" : null,
      text: modules[name]?.title ?? name })));
}

const loaded = {};

async function route() {
  const mine = ++token;
  const { name, path, query } = parse();
  const load = ROUTES[name];
  if (unmount) {
    try { unmount(); } catch (exc) { console.error(exc); }
    unmount = null;
  }
  const root = clear(document.getElementById("view"));
  if (!load) {
    root.append(h("p.error", { text: `no view "${name}"` }));
    renderNav(loaded, null);
    return;
  }
  try {
    loaded[name] = await load();
  } catch (exc) {
    root.append(h("p.error", { text: `the view "${name}" failed to load: ${exc.message}` }));
    return;
  }
  if (mine !== token) return; // another hash change came first
  renderNav(loaded, name);
  document.title = `ARAMIS · ${loaded[name].title}`;
  root.dataset.view = name;
  try {
    unmount = (await loaded[name].mount(root, { path, query })) || null;
  } catch (exc) {
    console.error(exc);
    toast(`${loaded[name].title}: ${exc.message}`);
  }
}

async function start() {
  // Titles for the navigation before any view is opened.
  await Promise.all(Object.entries(ROUTES).map(async ([name, load]) => {
    try { loaded[name] = await load(); } catch { /* shown when opened */ }
  }));
  const extras = await Promise.allSettled(SHELL_PARTS.map((load) => load()));
  for (const r of extras) if (r.status === "fulfilled" && r.value.start) r.value.start();
  window.addEventListener("hashchange", route);
  await route();
}

// Parts of the shell that stay on every view (the safety bar, the bus indicator).
const SHELL_PARTS = [() => import("./bus.js"), () => import("./safety.js")];

start();
