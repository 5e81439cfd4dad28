// motioncal fleet page: every cell on the shared database, read-only. Plain JavaScript.
// Reads GET /v1/cells with the token typed in (any registered cell's), kept in this tab only.
"use strict";

const fleet = { token: null, cells: [], chosen: null };
const el = (id) => document.getElementById(id);

function cellText(tag, text, cls) {
  const node = document.createElement(tag);
  node.textContent = text;
  if (cls) node.className = cls;
  return node;
}

function age(seconds) {
  if (seconds === null || seconds === undefined) return "—";
  const units = [[86400, "d"], [3600, "h"], [60, "min"]];
  for (const [size, unit] of units) if (seconds >= size) return `${(seconds / size).toFixed(1)} ${unit}`;
  return `${Math.round(seconds)} s`;
}

function number(v) {
  return v === null || v === undefined ? "—" : Number(v).toPrecision(6);
}

async function loadCells() {
  const headers = fleet.token ? { Authorization: `Bearer ${fleet.token}` } : {};
  const resp = await fetch("/v1/cells", { headers });
  if (resp.status === 401) {
    el("fleet-state").textContent = fleet.token ? "token refused" : "a token is needed";
    return;
  }
  if (!resp.ok) {
    el("fleet-state").textContent = `GET /v1/cells: ${resp.status}`;
    return;
  }
  fleet.cells = (await resp.json()).cells;
  el("fleet-state").textContent = `${fleet.cells.length} cell(s)`;
  renderCells();
  if (!fleet.chosen && fleet.cells.length) {
    fleet.chosen = (fleet.cells.find((c) => c.this_service) || fleet.cells[0]).name;
  }
  if (fleet.chosen) renderHistory(fleet.cells.find((c) => c.name === fleet.chosen));
}

function renderCells() {
  const rows = el("cell-rows");
  rows.replaceChildren();
  for (const cell of fleet.cells) {
    const tr = document.createElement("tr");
    const last = cell.last_calibration;
    const name = cellText("td", cell.name + (cell.this_service ? " (this service)" : ""));
    tr.append(
      name, cellText("td", cell.host), cellText("td", cell.arm || "—"),
      cellText("td", cell.camera || "—"), cellText("td", last ? last.job_id.slice(0, 8) : "none"),
      cellText("td", last ? last.verdict || "—" : "—"), cellText("td", last ? age(last.age_s) : "—"),
      cellText("td", cell.drift_check),
    );
    tr.className = "clickable";
    tr.onclick = () => { fleet.chosen = cell.name; renderHistory(cell); };
    rows.append(tr);
  }
  if (!fleet.cells.length) rows.append(cellText("tr", "no cell registered yet", "muted"));
}

function renderHistory(cell) {
  if (!cell) return;
  el("history-cell").textContent = cell.name;
  const calibrations = [];
  for (const p of cell.parameters) {
    for (const point of p.history) if (!calibrations.includes(point.job_id)) calibrations.push(point.job_id);
  }
  el("history-hint").textContent = calibrations.length ? "" : "no calibration with a report yet";
  const head = document.createElement("tr");
  head.append(cellText("th", "parameter"), cellText("th", "unit"));
  for (const id of calibrations) head.append(cellText("th", id.slice(0, 8)));
  el("history-head").replaceChildren(head);
  const body = el("history-rows");
  body.replaceChildren();
  for (const p of cell.parameters) {
    const tr = document.createElement("tr");
    tr.append(cellText("td", `${p.group}: ${p.name}`), cellText("td", p.unit));
    const byJob = Object.fromEntries(p.history.map((h) => [h.job_id, h]));
    for (const id of calibrations) {
      const h = byJob[id];
      tr.append(cellText("td", h ? number(h.value) + (h.sigma ? ` ± ${number(h.sigma)}` : "") : "—"));
    }
    body.append(tr);
  }
  if (window.drawParameterPlots) window.drawParameterPlots(cell); // drift.js
}

el("fleet-token-use").onclick = () => {
  fleet.token = el("fleet-token").value.trim() || null;
  el("fleet-token").value = "";
  loadCells();
};
el("fleet-refresh").onclick = loadCells;
loadCells();
