// The calls of the recordings view: the trajectory store's data sets, their samples and annotations, export
// and import (services/skill_learning/api.py), the task patterns and demonstrations (tasks_api.py,
// demonstrations_api.py). No state here: the view holds it.
import { get, del, post, errorFrom, ApiError } from "../api.js";

const SL = "/api/skill_learning";

export const datasets = () => get(`${SL}/datasets?limit=1000`);
export const dataset = (id) => get(`${SL}/datasets/${id}`);
export const remove = (id) => del(`${SL}/datasets/${id}`);
export const annotations = (id) => get(`${SL}/datasets/${id}/annotations`).then((r) => r.data);

/**
 * One stream's samples in [t0, t1] (absolute s; unset: the whole stream), decimated by the service to at most
 * ``maxPoints`` ("minmax" keeps each bucket's extremes, for a plot of values; "stride" every n-th sample, for
 * derivatives). The answer's ``total`` says how many samples the range holds before decimation.
 */
export function samples(id, stream, { t0 = null, t1 = null, maxPoints = 1000, mode = "minmax", signal } = {}) {
  const q = new URLSearchParams({ max_points: String(maxPoints), mode, limit: String(Math.max(2 * maxPoints, 10)) });
  if (t0 !== null) q.set("t0", String(t0));
  if (t1 !== null) q.set("t1", String(t1));
  return get(`${SL}/datasets/${id}/samples/${encodeURIComponent(stream)}?${q}`, { signal });
}

export const exportUrl = (id) => `${SL}/datasets/${id}/export`;
export const csvUrl = (id, stream) => `${SL}/datasets/${id}/export?format=csv&stream=${encodeURIComponent(stream)}`;

/**
 * Imports an NPZ export (a File or Blob) as a new data set, named ``name`` or as the file says.
 * ``onProgress(sent, total)`` reports the upload (XMLHttpRequest: fetch cannot); the service reports nothing
 * while it writes, so the caller shows the time since the upload ended.
 */
export function importNpz(file, { name = "", onProgress = () => {}, onUploaded = () => {} } = {}) {
  return new Promise((resolve, reject) => {
    const xhr = new XMLHttpRequest();
    const q = name ? `?name=${encodeURIComponent(name)}` : "";
    xhr.open("POST", `${SL}/datasets/import${q}`);
    xhr.setRequestHeader("content-type", "application/octet-stream");
    xhr.upload.onprogress = (e) => onProgress(e.loaded, e.lengthComputable ? e.total : file.size);
    xhr.upload.onload = () => onUploaded();
    xhr.onerror = () => reject(new ApiError(0, "the frontend cannot be reached"));
    xhr.onload = () => {
      let body = null;
      try {
        body = xhr.responseText ? JSON.parse(xhr.responseText) : null;
      } catch {
        body = xhr.responseText;
      }
      if (xhr.status >= 200 && xhr.status < 300) resolve(body);
      else reject(errorFrom(xhr.status, body));
    };
    xhr.send(file);
  });
}

export const tasks = () => get(`${SL}/tasks?limit=1000`).then((r) => r.data);
export const task = (id) => get(`${SL}/tasks/${id}`);

/**
 * Submits the data set as a demonstration of the task ("Get primitives", thesis 3.4.5). Resolves with the
 * accepted demonstration, or with ``{rejected: true, ...body}`` for a demonstration that does not fit the task
 * (422 demonstration_rejected: ``field`` names the tasklet, ``details.reason`` why); other refusals throw.
 */
export async function submitDemonstration(body) {
  try {
    return await post(`${SL}/demonstrations`, body);
  } catch (exc) {
    if (exc instanceof ApiError && exc.status === 422 && exc.body?.error === "demonstration_rejected") {
      return { rejected: true, ...exc.body };
    }
    throw exc;
  }
}
