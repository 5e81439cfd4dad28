// motioncal API reference: reads the service's /openapi.json and lists every endpoint with
// its parameters, request body and responses. No library, no network beyond this service.
"use strict";

const esc = (s) => String(s ?? "").replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
const refName = (schema) => (schema && schema.$ref ? schema.$ref.split("/").pop() : schema && schema.type) || "";

function schemaTable(name, schemas) {
  const s = schemas[name];
  if (!s || !s.properties) return "";
  const required = new Set(s.required || []);
  const rows = Object.entries(s.properties).map(([k, v]) =>
    `<tr><td><code>${esc(k)}</code>${required.has(k) ? " *" : ""}</td><td>${esc(refName(v) || (v.anyOf || []).map(refName).join(" | "))}</td>` +
    `<td>${esc(v.description || v.title || "")}</td></tr>`);
  return `<details><summary>${esc(name)}</summary><table>${rows.join("")}</table></details>`;
}

function operation(method, path, op, schemas) {
  const params = (op.parameters || []).map((p) =>
    `<tr><td><code>${esc(p.name)}</code> (${esc(p.in)})${p.required ? " *" : ""}</td><td>${esc(refName(p.schema))}</td><td>${esc(p.description || "")}</td></tr>`);
  const body = op.requestBody && op.requestBody.content && op.requestBody.content["application/json"];
  const bodyName = body ? refName(body.schema) : "";
  const responses = Object.entries(op.responses || {}).map(([code, r]) => {
    const json = r.content && r.content["application/json"];
    return `<li><b>${esc(code)}</b> ${esc(r.description || "")} ${json ? `<code>${esc(refName(json.schema))}</code>` : ""}</li>`;
  });
  return `<div class="op" data-path="${esc(path)}"><h3><span class="badge">${esc(method.toUpperCase())}</span> <code>${esc(path)}</code> ${esc(op.summary || "")}</h3>` +
    `<p>${esc(op.description || "")}</p>` +
    (params.length ? `<table><thead><tr><th>parameter</th><th>type</th><th></th></tr></thead>${params.join("")}</table>` : "") +
    (bodyName ? `<p>request body: <code>${esc(bodyName)}</code></p>${schemaTable(bodyName, schemas)}` : "") +
    `<ul>${responses.join("")}</ul></div>`;
}

async function main() {
  const spec = await (await fetch("/openapi.json")).json();
  const schemas = (spec.components && spec.components.schemas) || {};
  document.getElementById("docs-version").textContent = `${spec.info.title} ${spec.info.version}`;
  document.getElementById("docs-intro").textContent = spec.info.description || "";
  const out = [];
  for (const [path, ops] of Object.entries(spec.paths)) {
    for (const [method, op] of Object.entries(ops)) out.push(operation(method, path, op, schemas));
  }
  document.getElementById("docs-paths").innerHTML = out.join("");
}

main().catch((err) => { document.getElementById("docs-intro").textContent = `cannot read /openapi.json: ${err.message}`; });
