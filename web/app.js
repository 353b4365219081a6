"use strict";

function cell(text, cls) {
  const td = document.createElement("td");
  td.textContent = text;
  if (cls) td.className = cls;
  return td;
}

function renderServices(services) {
  const body = document.querySelector("#services tbody");
  body.replaceChildren(...services.map((s) => {
    const tr = document.createElement("tr");
    tr.dataset.service = s.service;
    tr.append(
      cell(s.service),
      cell(s.alive ? s.status : "no heartbeat", s.alive ? "alive" : "dead"),
      cell(String(s.pid)),
      cell(`${s.age.toFixed(1)} s ago`),
    );
    return tr;
  }));
}

async function loadCell() {
  const response = await fetch("/api/cell");
  if (!response.ok) return;
  const c = await response.json();
  document.getElementById("cell-name").textContent = c.name;
  document.getElementById("cell-description").textContent = c.description;
  const body = document.querySelector("#arms tbody");
  body.replaceChildren(...c.arms.map((a) => {
    const tr = document.createElement("tr");
    tr.append(
      cell(a.name),
      cell(a.model),
      cell(a.role),
      cell(a.instrument ? a.instrument.kind : "—"),
      cell(a.port || "—"),
      cell(`${a.controller.protocol} ${a.controller.host}:${a.controller.port}`),
    );
    return tr;
  }));
}

async function loadHealth() {
  const response = await fetch("/api/health");
  if (!response.ok) return;
  const h = await response.json();
  document.getElementById("bus").textContent = `bus ${h.bus}`;
  renderServices(h.data);
}

function watchHealth() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  const socket = new WebSocket(`${scheme}://${location.host}/ws/health`);
  socket.onmessage = (event) => renderServices(JSON.parse(event.data).data);
  socket.onclose = () => setTimeout(watchHealth, 2000);
}

loadHealth();
loadCell();
watchHealth();
