// The calls of the online-control dialog (thesis 3.4.1): the gateway's online control and collision switch,
// the recorder's current activity. No state here: the view holds it.
import { get, post, put } from "../api.js";

const GW = "/api/robot_gateway";
const SL = "/api/skill_learning";

export const arms = () => get(`${GW}/arms`).then((r) => r.data);
export const online = () => get(`${GW}/online`);
/** ``body``: {program, arms, write_data, dataset, operator, notes} (services/robot_gateway/online.py). */
export const start = (body) => post(`${GW}/online/start`, body);
export const stop = () => post(`${GW}/online/stop`, { wait: 10 });
export const collision = () => get(`${GW}/collision`);
export const setCollision = (enabled) => put(`${GW}/collision`, { enabled });
export const recording = () => get(`${SL}/recording`);
/** The "Current Activity" box: an integer code and its label, from now on (shared/schemas/samples.py). */
export const activity = (code, label) => post(`${SL}/recording/activity`, { code, label });
