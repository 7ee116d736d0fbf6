// The site overview: a card per cell (sparkline of the pour, fill against
// the target, health), filtering and sorting, the site's figures over a
// chosen window, and the alarms panel with operators' acknowledgements.
// Uses app.js's helpers ($, esc, fmt, headers, listen, readingText, reportHref).
"use strict";

const cardCache = new Map(); // cell -> { el, html }
let lastCells = [];
const lastStates = new Map();

/** An inline SVG line of the pour's estimate, with the target dashed. */
function sparkline(c) {
  const h = c.container_height_mm || Math.max(...c.spark, c.target_h_air_mm || 0, 1);
  const y = (v) => (24 * (1 - Math.min(Math.max(v / h, 0), 1))).toFixed(1);
  const n = c.spark.length;
  const pts = c.spark.map((v, i) => `${n > 1 ? (100 * i / (n - 1)).toFixed(1) : 50},${y(v)}`).join(" ");
  const target = c.target_h_air_mm == null ? ""
    : `<line x1="0" x2="100" y1="${y(c.target_h_air_mm)}" y2="${y(c.target_h_air_mm)}" class="spark-target"/>`;
  return `<svg class="spark" viewBox="0 -1 100 26" preserveAspectRatio="none" aria-label="H_a since the pour began">
    ${target}${n ? `<polyline points="${pts}"/>` : ""}</svg>`;
}

function cardHtml(c) {
  const fill = c.fill == null ? 0 : c.fill * 100;
  const targetFill = c.target_h_air_mm == null || !c.container_height_mm ? null
    : 100 * (1 - c.target_h_air_mm / c.container_height_mm);
  const hl = c.health;
  const health = hl.stale ? "stale" : hl.degraded ? "degraded inputs" : "ok";
  return `
    <h3><span>${esc(c.cell)}</span><span class="state ${esc(c.state)}">${esc(c.state)}</span></h3>
    <div class="muted">${esc(c.container_name || "container unknown")}</div>
    ${sparkline(c)}
    <div class="fill" title="fill against the target"><div style="width:${fill.toFixed(0)}%"></div>
      ${targetFill == null ? "" : `<span class="fill-target" style="left:${Math.max(0, Math.min(100, targetFill)).toFixed(0)}%"></span>`}</div>
    <div>H<sub>a</sub> <b class="h-air">${readingText(c)}</b> · target ${fmt(c.target_h_air_mm)} mm</div>
    ${c.stale_estimate ? `<div class="muted bad">no estimate for ${fmt(c.estimate_age_ms / 1000, 0)} s</div>` : ""}
    <div class="muted health ${health === "ok" ? "" : "bad"}">${esc(health)} · ${hl.agents.length} agent${hl.agents.length === 1 ? "" : "s"} alive</div>
    ${hl.last_fault ? `<div class="muted last-fault" title="${esc(hl.last_fault)}">last fault: ${esc(hl.last_fault)}</div>` : ""}`;
}

const ATTENTION = { Fault: 0, Aborted: 1, Stopping: 2, Pouring: 3, Armed: 4 };
const SORTS = {
  cell: (a, b) => a.cell.localeCompare(b.cell, undefined, { numeric: true }),
  state: (a, b) => a.state.localeCompare(b.state) || SORTS.cell(a, b),
  fill: (a, b) => (b.fill ?? -1) - (a.fill ?? -1) || SORTS.cell(a, b),
  attention: (a, b) => (ATTENTION[a.state] ?? 9) - (ATTENTION[b.state] ?? 9)
    || (b.health.stale - a.health.stale) || SORTS.cell(a, b),
};
const FILTERS = {
  all: () => true,
  running: (c) => ["Armed", "Pouring", "Stopping"].includes(c.state),
  faults: (c) => ["Fault", "Aborted"].includes(c.state),
  stale: (c) => c.health.stale || c.stale_estimate,
};

function renderCards(cells) {
  lastCells = cells;
  const text = $("filter").value.trim().toLowerCase();
  const shown = cells
    .filter(FILTERS[$("state-filter").value] || FILTERS.all)
    .filter((c) => !text || c.cell.toLowerCase().includes(text)
      || (c.container_name || "").toLowerCase().includes(text))
    .sort(SORTS[$("sort").value] || SORTS.cell);
  const els = shown.map((c) => {
    let e = cardCache.get(c.cell);
    if (!e) {
      const a = document.createElement("a");
      a.href = "#/cell/" + encodeURIComponent(c.cell);
      a.dataset.cell = c.cell;
      e = { el: a, html: "" };
      cardCache.set(c.cell, e);
    }
    // Only a card that changed is rewritten: 100 cells at 10 events a second.
    const html = cardHtml(c);
    if (html !== e.html) { e.el.innerHTML = html; e.html = html; }
    e.el.className = "card" + (c.stale_estimate ? " stale" : "");
    return e.el;
  });
  const box = $("cards");
  const same = box.children.length === els.length && els.every((el, i) => box.children[i] === el);
  if (!same) box.replaceChildren(...els);
  $("shown").textContent = `${shown.length} of ${cells.length} cells`;
  // When the first cards were painted, for the browser test's measure.
  if (!window.overviewFirstPaint && els.length) {
    window.overviewFirstPaint = { cells: els.length };
    requestAnimationFrame(() => setTimeout(() => { window.overviewFirstPaint.ms = performance.now(); }));
  }
  $("empty").hidden = cells.length > 0;
}

/** A cell that has just faulted or aborted is listed at once (until the
 * alarms, asked at once too, come back with it). */
function watchStates(cells) {
  let alarm = false;
  for (const c of cells) {
    const was = lastStates.get(c.cell);
    if (was !== undefined && was !== c.state && (c.state === "Fault" || c.state === "Aborted")) {
      alarm = true;
      const row = document.createElement("tr");
      row.className = "open";
      row.dataset.cell = c.cell;
      row.innerHTML = `<td>${new Date().toLocaleTimeString()}</td><td>${esc(c.cell)}</td>
        <td class="bad">${esc(c.state.toLowerCase())}</td><td>${esc(c.fault_reason || "")}</td><td></td>
        <td><span class="muted">being recorded…</span></td>`;
      $("alarms").tBodies[0].prepend(row);
    }
    lastStates.set(c.cell, c.state);
  }
  if (alarm) { loadAlarms(); setTimeout(loadAlarms, 1500); }
}

async function loadFigures() {
  const r = await fetch(`/api/site/figures?window_s=${$("window").value}`, { headers: headers(false) });
  if (!r.ok) { $("figures").textContent = `figures unavailable (${r.status})`; return; }
  const f = await r.json();
  const pct = (v) => (v == null ? "–" : (100 * v).toFixed(0) + " %");
  $("figures").innerHTML = [
    ["pours", f.pours + (f.capped ? "+" : "")], ["within 5 mm (scale)", f.judged ? `${pct(f.within_5mm)} of ${f.judged}` : "none judged"],
    ["mean |error|", f.mean_abs_error_mm == null ? "–" : fmt(f.mean_abs_error_mm) + " mm"],
    ["faults", f.faults], ["aborted", f.aborted], ["pours per hour", fmt(f.pours_per_hour)],
  ].map(([k, v]) => `<div><span class="muted">${k}</span><b>${esc(v)}</b></div>`).join("");
}

async function loadAlarms() {
  const r = await fetch("/api/alarms", { headers: headers(false) });
  if (!r.ok) return;
  const alarms = await r.json();
  $("alarm-count").textContent = alarms.filter((a) => !a.acked_by).length || "";
  $("alarms").tBodies[0].innerHTML = alarms.map((a) => {
    const cell = a.cell.split("/").pop();
    const ack = a.acked_by
      ? `<span class="muted" title="${esc(a.ack_note || "")}">acknowledged by ${esc(a.acked_by)}, ${new Date(a.acked_ns / 1e6).toLocaleTimeString()}</span>`
      : a.logged ? `<button class="ack" data-cell="${esc(cell)}" data-pour="${a.pour_id}" data-started="${a.started_ns}">Acknowledge</button>`
        : `<span class="muted">being recorded…</span>`;
    const report = a.logged ? `<a href="${reportHref(a)}">report</a>` : "";
    return `<tr class="${a.acked_by ? "acked" : "open"}" data-cell="${esc(cell)}" data-pour="${a.pour_id}">
      <td>${new Date(a.time_ns / 1e6).toLocaleTimeString()}</td><td>${esc(cell)}</td>
      <td class="bad">${esc(a.outcome)}</td><td>${esc(a.reason)}</td><td>${report}</td><td>${ack}</td></tr>`;
  }).join("") || `<tr><td colspan="6" class="muted">no faults or aborts in the last 24 h</td></tr>`;
  document.querySelectorAll("button.ack").forEach((b) => { b.onclick = () => acknowledge(b.dataset); });
}

async function acknowledge(d) {
  const note = window.prompt(`Acknowledge pour ${d.pour} of ${d.cell}: a note (optional)`, "");
  if (note === null) return;
  const r = await fetch(`/api/cells/${encodeURIComponent(d.cell)}/pours/${d.pour}/ack`, {
    method: "POST", headers: headers(true), body: JSON.stringify({ started_ns: Number(d.started), note }),
  });
  const j = await r.json().catch(() => ({}));
  $("alarm-result").textContent = r.ok ? `pour ${d.pour} of ${d.cell} acknowledged` : `refused (${r.status}): ${j.error}`;
  loadAlarms();
}

let overviewTimer = null;
function showOverview() {
  $("overview").hidden = false;
  $("cell").hidden = true;
  for (const id of ["filter", "state-filter", "sort"]) $(id).oninput = () => renderCards(lastCells);
  $("window").onchange = loadFigures;
  loadFigures();
  loadAlarms();
  clearInterval(overviewTimer);
  overviewTimer = setInterval(() => { if (!$("overview").hidden) { loadFigures(); loadAlarms(); } }, 10000);
  listen("/api/events", "cells", (cells) => { watchStates(cells); renderCards(cells); });
}
