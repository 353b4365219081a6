// Form fields for one model of the task's JSON schema (GET /api/skill_learning/tasks/schema, pydantic's
// draft 2020-12 output): so a field the task model gains shows up in the side panel without a change here.
//
// Handled: enums (a select), strings (the length as the input's own limit; a pattern is the service's to check, and its problem is shown on the field), numbers, booleans,
// optional values (pydantic's anyOf [..., {"type": "null"}]: an empty input is null), nested models (a
// fieldset). Arrays and maps (tracks, tasklets, relations, the initial conditions) are what the timeline
// edits, so they get no field. A field whose values are ids of the task (a partner, a synced event's ref) is
// a select of those ids through ``choices``; that knowledge is the editor's, since the schema says "string".
import { h } from "../dom.js";

function resolve(schema, prop) {
  if (prop.$ref) return { ...schema.$defs[prop.$ref.split("/").pop()], ...without(prop, "$ref") };
  if (prop.anyOf) {
    const real = prop.anyOf.filter((p) => p.type !== "null");
    if (real.length === 1) return { ...resolve(schema, real[0]), ...without(prop, "anyOf"), nullable: prop.anyOf.length > real.length };
  }
  return prop;
}

function humanize(name) {
  const words = name.replace(/_/g, " ");
  return words.charAt(0).toUpperCase() + words.slice(1);
}

function without(obj, key) {
  const { [key]: _, ...rest } = obj;
  return rest;
}

/**
 * The fields of ``$defs[defName]`` for ``value``.
 * options: prefix (path of value, "event."), onChange(path, value), disabled, choices {path: [ids]},
 * hide (Set of paths), problems (Map path -> [message]), only (list of property names).
 */
export function schemaFields(schema, defName, value, options) {
  return fieldsOf(schema, schema.$defs[defName], value, options);
}

function fieldsOf(schema, model, value, options) {
  const { prefix = "", hide = new Set(), only = null } = options;
  const out = [];
  const required = new Set(model.required || []);
  for (const [name, raw] of Object.entries(model.properties || {})) {
    if (only && !only.includes(name)) continue;
    const path = `${prefix}${name}`;
    if (hide.has(path)) continue;
    // A model's own title ("GripperState") is no field's name: the property's title, else its name.
    const prop = { ...resolve(schema, raw), title: raw.title ?? humanize(name) };
    const current = value?.[name];
    if (prop.type === "array" || (prop.type === "object" && !prop.properties)) continue;
    if (prop.type === "object") {
      out.push(h("fieldset.schema-group", { dataset: { field: path } },
        h("legend", { text: prop.title || name }),
        prop.description ? h("p.help", { text: prop.description }) : null,
        (options.problems?.get(path) || []).map((m) => h("span.problem", { text: m })),
        fieldsOf(schema, prop, current, { ...options, prefix: `${path}.`, only: null })));
      continue;
    }
    out.push(field(path, name, prop, current, required.has(name), options));
  }
  return out;
}

function field(path, name, prop, current, required, { onChange, disabled, choices = {}, problems = new Map() }) {
  const label = prop.title || name;
  const bad = problems.get(path) || [];
  const commit = (v) => onChange(path, v);
  let input;
  const options = choices[path] ?? prop.enum ?? null;
  if (options) {
    const list = [...options];
    if (current != null && !list.includes(current)) list.push(current); // a dangling id stays visible
    input = h("select", { name: path, disabled, on: { change: (e) => commit(e.target.value === "" ? null : e.target.value) } },
      prop.nullable || current == null ? h("option", { value: "", text: "—" }) : null,
      list.map((v) => h("option", { value: v, text: v, selected: v === current })));
    if (current == null) input.value = "";
  } else if (prop.type === "boolean") {
    input = h("input", { type: "checkbox", name: path, disabled, checked: Boolean(current), on: { change: (e) => commit(e.target.checked) } });
  } else if (prop.type === "number" || prop.type === "integer") {
    input = h("input", {
      type: "number", name: path, step: "any", disabled, value: current ?? "",
      on: { change: (e) => commit(e.target.value === "" ? null : Number(e.target.value)) },
    });
  } else {
    const long = (prop.maxLength ?? 0) > 1000;
    input = h(long ? "textarea" : "input", {
      type: long ? null : "text", name: path, disabled, rows: long ? 4 : null,
      value: long ? null : current ?? "", text: long ? current ?? "" : null,
      maxLength: prop.maxLength ?? null,
      required: required && !prop.nullable,
      on: { change: (e) => commit(e.target.value === "" && prop.nullable ? null : e.target.value) },
    });
  }
  return h("label.schema-field", { class: bad.length ? "has-problem" : "", dataset: { field: path } },
    h("span.name", { text: label }),
    input,
    prop.description ? h("span.help", { text: prop.description }) : null,
    bad.map((m) => h("span.problem", { text: m })));
}
