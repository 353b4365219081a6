// The planner's API (services/planner/api.py) as the key-frame editor uses it, below the frontend's
// /api/planner/ proxy. Every call goes through ../api.js: its ApiError carries the service's message and field.
import { del, get, patch, post, put } from "../api.js";

const BASE = "/api/planner";
const enc = encodeURIComponent;

export const listTrajectories = () => get(`${BASE}/trajectories?limit=1000`);
export const getTrajectory = (id) => get(`${BASE}/trajectories/${id}`);
export const createTrajectory = (body) => post(`${BASE}/trajectories`, body);
export const replaceTrajectory = (id, body) => put(`${BASE}/trajectories/${id}`, body);
export const deleteTrajectory = (id) => del(`${BASE}/trajectories/${id}`);
export const copyTrajectory = (id) => post(`${BASE}/trajectories/${id}/copy`, {});
export const insertKeyframe = (id, arm, kf) => post(`${BASE}/trajectories/${id}/tracks/${enc(arm)}/keyframes`, kf);
export const editKeyframe = (id, arm, index, changes) =>
  patch(`${BASE}/trajectories/${id}/tracks/${enc(arm)}/keyframes/${index}`, changes);
export const deleteKeyframe = (id, arm, index) => del(`${BASE}/trajectories/${id}/tracks/${enc(arm)}/keyframes/${index}`);
/** The arm's current posture as a key-frame at ``time`` (teach-in), in the track's ``space``. */
export const posture = (arm, time, space) => get(`${BASE}/arms/${enc(arm)}/posture?time=${time}&space=${space}`);
export const plan = (definition) => post(`${BASE}/plan`, definition);
export const approach = (id) => post(`${BASE}/trajectories/${id}/approach`, {});
export const execute = (id, body) => post(`${BASE}/trajectories/${id}/execute`, body);
export const listRuns = (trajectoryId) => get(`${BASE}/runs${trajectoryId ? `?trajectory_id=${trajectoryId}` : ""}`);
export const getRun = (id) => get(`${BASE}/runs/${id}`);
export const runCommand = (id, command) => post(`${BASE}/runs/${id}/${command}`, {});

/** What the store takes (PUT, POST): the trajectory without what the store adds (id, created, updated). */
export function bodyOf(t) {
  return { name: t.name, description: t.description ?? "", interpolation: t.interpolation, tracks: t.tracks };
}

/** What the planner plans (POST /api/plan): the interpolation and the tracks. */
export function definitionOf(t) {
  return { interpolation: t.interpolation, tracks: t.tracks };
}
