// The header's bus indicator: the bus the frontend is on, or that the frontend cannot be reached.
import { get } from "./api.js";

export async function start() {
  const el = document.getElementById("bus");
  const show = async () => {
    try {
      const health = await get("/api/health");
      el.textContent = `bus ${health.bus}`;
      el.className = "muted";
    } catch (exc) {
      el.textContent = `frontend unreachable: ${exc.message}`;
      el.className = "dead";
    }
  };
  await show();
  setInterval(show, 5000);
}
