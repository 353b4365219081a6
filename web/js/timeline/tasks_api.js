// The task-pattern API of skill_learning (services/skill_learning/tasks_api.py) as the editor uses it.
import { del, get, post, put } from "../api.js";

const BASE = "/api/skill_learning/tasks";

export const listTasks = () => get(`${BASE}?limit=1000`);
export const getTask = (id) => get(`${BASE}/${encodeURIComponent(id)}`);
export const taskSchema = () => get(`${BASE}/schema`);
export const validateTask = (task, signal) => post(`${BASE}/validate`, task, { signal });
export const createTask = (task) => post(BASE, task);
export const updateTask = (id, task) => put(`${BASE}/${id}`, task);
export const copyTask = (id) => post(`${BASE}/${id}/copy`);
export const deleteTask = (id) => del(`${BASE}/${id}`);

/** The task's own fields, without what the store adds (id, created, builtin): what validate and PUT take. */
export function bodyOf(stored) {
  const { name, description, initial_condition, tracks, relations } = stored;
  return { name, description, initial_condition, tracks, relations };
}
