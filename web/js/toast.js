// Messages a person must see: refusals with the service's reason, failures, confirmations.
import { h } from "./dom.js";

export function toast(message, kind = "error", ms = 6000) {
  const box = document.getElementById("toasts");
  const el = h(`div.toast.${kind}`, { role: kind === "error" ? "alert" : "status", text: message });
  box.append(el);
  setTimeout(() => el.remove(), ms);
  return el;
}

/** Runs ``fn``; an error is shown as a toast (its message, the field it names) and returned, never thrown. */
export async function attempt(fn, what = "") {
  try {
    return await fn();
  } catch (exc) {
    toast(`${what ? `${what}: ` : ""}${exc.message}${exc.field ? ` (field ${exc.field})` : ""}`);
    return exc;
  }
}
