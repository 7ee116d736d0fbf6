// The operator dashboard: the overview of every cell and one cell's view,
// fed by the gateway's server-sent events; actions through the REST API.
"use strict";

const $ = (id) => document.getElementById(id);
// Text from the wire (ids, fault reasons) goes into innerHTML escaped.
const esc = (s) => String(s).replace(/[&<>"']/g, (ch) => `&#${ch.charCodeAt(0)};`);
const fmt = (v, d = 1) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));
const tokenInput = $("token");
tokenInput.value = localStorage.getItem("pour-token") || "";
tokenInput.addEventListener("change", () => {
  localStorage.setItem("pour-token", tokenInput.value);
  signIn().then(route);
});

// Event streams cannot carry a bearer header, so the token is traded for a
// session cookie (HttpOnly, SameSite=Strict) that the streams then carry.
async function signIn() {
  if (!tokenInput.value) return;
  const r = await fetch("/api/session", { method: "POST", headers: headers(false) });
  $("conn").title = r.ok ? "" : "sign-in refused: " + r.status;
}

function headers(json) {
  const h = {};
  if (json) h["content-type"] = "application/json";
  if (tokenInput.value) h["authorization"] = "Bearer " + tokenInput.value;
  return h;
}

let source = null;
function listen(url, event, onData) {
  if (source) source.close();
  source = new EventSource(url);
  source.addEventListener(event, (e) => onData(JSON.parse(e.data)));
  source.onopen = () => { $("conn").textContent = "live"; $("conn").className = "conn live"; };
  source.onerror = () => { $("conn").textContent = "reconnecting…"; $("conn").className = "conn"; };
}

// What the estimate says, in words where a number cannot be true: before the
// flow is established it is a guess, and beyond the container it is empty or full.
const READINGS = { no_estimate: "no estimate yet", waiting_for_flow: "waiting for flow",
  no_flow: "no flow", empty: "empty", full: "full" };
function readingText(c) {
  if (c.reading !== "height") return READINGS[c.reading] || "–";
  return fmt(c.h_air_mm) + (c.sigma_mm == null ? "" : " ± " + fmt(2 * c.sigma_mm)) + " mm";
}

// The overview (cards, figures, alarms) is overview.js.

// ---- one cell ---------------------------------------------------------------

const WINDOW_S = 90;
let hChart = null, profileChart = null, ftChart = null, series = null, ftSeries = null, current = null;
let shownContainer;

function makeCharts() {
  const width = Math.max(300, $("chart-h").clientWidth || 700);
  hChart = new uPlot({
    width, height: 300,
    scales: { x: { time: true }, y: { auto: true } },
    series: [{}, { label: "estimate", stroke: "#1f6feb", width: 2 }, { label: "raw", stroke: "#9db8e8" },
      { label: "truth", stroke: "#2d8a4e", dash: [6, 4] }, { label: "target", stroke: "#c93c37", dash: [2, 3] },
      { label: "+2σ", stroke: "rgba(31,111,235,0.25)" }, { label: "−2σ", stroke: "rgba(31,111,235,0.25)" }],
    // The estimate's uncertainty: a band two standard deviations either side.
    bands: [{ series: [5, 6], fill: "rgba(31,111,235,0.12)" }],
  }, [[], [], [], [], [], [], []], $("chart-h"));
  profileChart = new uPlot({
    width: Math.max(260, $("chart-profile").clientWidth || 320), height: 300,
    scales: { x: { time: false }, y: { auto: true } },
    axes: [{ label: "height (mm)" }, { label: "radius (mm)" }],
    series: [{ label: "h" }, { label: "known", stroke: "#2d8a4e", width: 2 },
      { label: "fit", stroke: "#1f6feb", width: 2 }, { label: "points", stroke: "#9db8e8", width: 0, points: { show: true, size: 4 } }],
  }, [[], [], [], []], $("chart-profile"));
  ftChart = new uPlot({
    width: Math.max(260, $("chart-ft").clientWidth || 320), height: 200,
    scales: { x: { time: true }, y: { auto: true } },
    series: [{}, { label: "Fx", stroke: "#d08c2c" }, { label: "Fy", stroke: "#7d4fb5" },
      { label: "Fz", stroke: "#2d8a4e" }, { label: "|F|", stroke: "#1d232b", width: 2 }],
  }, [[], [], [], [], []], $("chart-ft"));
  // uPlot draws at a fixed size: follow the panels when the window changes.
  for (const [chart, id, min] of [[hChart, "chart-h", 300], [profileChart, "chart-profile", 260], [ftChart, "chart-ft", 260]]) {
    new ResizeObserver(() => {
      const w = Math.max(min, $(id).clientWidth);
      if (w !== chart.width) chart.setSize({ width: w, height: chart.height });
    }).observe($(id));
  }
}

// The cell's spectrogram and F/T as the gateway sends them: an event with
// `signals_from` replaces what is drawn (the pour from its start, at most
// 90 s, or from the opening), the others append. Columns are base64 bytes.
const KEEP_COLUMNS = 2816;
let columns = [];

function onSignals(msg) {
  if (msg.signals_from) { columns = []; ftSeries = [[], [], [], [], []]; }
  for (const c of msg.columns) columns.push(Uint8Array.from(atob(c), (ch) => ch.charCodeAt(0)));
  if (columns.length > KEEP_COLUMNS) columns.splice(0, columns.length - KEEP_COLUMNS);
  if (msg.columns.length || msg.signals_from) drawColumns();
  for (const p of msg.ft) ftSeries.forEach((s, i) => s.push(p[i]));
  const last = ftSeries[0][ftSeries[0].length - 1];
  while (ftSeries[0].length && ftSeries[0][0] < last - WINDOW_S) ftSeries.forEach((s) => s.shift());
  if (msg.ft.length || msg.signals_from) ftChart.setData(ftSeries);
}

// The whole pour so far, low frequencies at the bottom: a pixel a column,
// from the right, until the pour is wider than the canvas; then squeezed,
// each pixel the loudest of its columns (a resonance stays visible).
function drawColumns() {
  const cv = $("waterfall"), g = cv.getContext("2d");
  const n = columns.length, w = Math.min(n, cv.width), h = cv.height;
  g.clearRect(0, 0, cv.width, h);
  if (!w) return;
  const img = g.createImageData(w, h);
  for (let x = 0; x < w; x++) {
    const a = Math.floor(x * n / w), b = Math.max(a + 1, Math.floor((x + 1) * n / w));
    for (let bin = 0; bin < h; bin++) {
      let m = 0;
      for (let k = a; k < b; k++) m = Math.max(m, columns[k][bin] || 0);
      const v = m / 255, i = ((h - 1 - bin) * w + x) * 4;
      img.data[i] = Math.min(255, 3 * v * 255);
      img.data[i + 1] = Math.max(0, Math.min(255, (3 * v - 1) * 255));
      img.data[i + 2] = Math.max(0, Math.min(255, (3 * v - 2) * 255 + 60 * (1 - v)));
      img.data[i + 3] = 255;
    }
  }
  g.putImageData(img, cv.width - w, 0);
}

function profileData(d) {
  const known = d.container_profile || [];
  const p = d.profile;
  const hs = new Set(known.map((k) => k[0]));
  if (p) p.points.forEach((q) => hs.add(q[0]));
  const xs = [...hs].sort((a, b) => a - b);
  const interp = (h) => {
    for (let i = 1; i < known.length; i++) {
      if (h <= known[i][0]) {
        const [h0, r0] = known[i - 1], [h1, r1] = known[i];
        return r0 + (r1 - r0) * (h - h0) / (h1 - h0 || 1);
      }
    }
    return null;
  };
  const fit = (h) => p && h >= p.valid_from_mm && h <= p.valid_to_mm
    ? p.coefficients.reduce((s, c, i) => s + c * h ** i, 0) : null;
  const pts = new Map((p ? p.points : []).map((q) => [q[0], q[1]]));
  return [xs, xs.map(interp), xs.map(fit), xs.map((h) => pts.get(h) ?? null)];
}

// The pour so far, as the gateway kept it: [t, estimate, raw, truth, target, sigma].
function fillCourse(points) {
  series = [[], [], [], [], [], [], []];
  for (const [t, est, raw, truth, target, sigma] of points) {
    const band = sigma == null || est == null ? null : 2 * sigma;
    [t, est, raw, truth, target, band == null ? null : est + band, band == null ? null : est - band]
      .forEach((v, i) => series[i].push(v));
  }
  hChart.setData(series);
}

function onCell(msg) {
  const d = msg.detail;
  if (msg.course) fillCourse(msg.course);
  onSignals(msg);
  $("cell-title").textContent = `${d.cell} — ${d.container_name || "container unknown"}`;
  $("facts").innerHTML = [
    ["state", d.state], ["H_a", readingText(d)], ["target", fmt(d.target_h_air_mm) + " mm"],
    ["volume", fmt(d.volume_ml, 0) + " ml"], ["dH/dt", fmt(d.dh_air_dt_mm_s) + " mm/s"],
    ["± (1σ)", d.sigma_mm == null ? "–" : fmt(d.sigma_mm) + " mm"],
    ["resonance", d.resonance_hz == null ? "–" : fmt(d.resonance_hz, 0) + " Hz"],
    ["model", d.model_outvoted ? "outvoted by the scale" : "listened to"],
    ["latency", fmt(d.latency_ms) + " ms"], ["truth", fmt(d.true_h_air_mm) + " mm"],
    ["stopped by", d.fault_reason || d.stop_cause || "–"],
    ["end correction", endCorrection(d.end_correction)],
  ].map(([k, v]) => `<div><span class="muted">${k}</span><b>${esc(v)}</b></div>`).join("");
  if (d.estimate_time_ns) {
    const t = d.estimate_time_ns / 1e9;
    const [xs, est, raw, truth, target, hi, lo] = series;
    if ((!xs.length || t > xs[xs.length - 1]) && d.reading !== "no_estimate") {
      xs.push(t); est.push(d.reading === "height" ? d.h_air_mm : null); raw.push(d.h_air_raw_mm);
      truth.push(d.true_h_air_mm); target.push(d.target_h_air_mm);
      const band = d.sigma_mm == null || d.h_air_mm == null ? null : 2 * d.sigma_mm;
      hi.push(band == null ? null : d.h_air_mm + band); lo.push(band == null ? null : d.h_air_mm - band);
      while (xs.length && xs[0] < t - WINDOW_S) series.forEach((s) => s.shift());
      hChart.setData(series);
    }
  }
  profileChart.setData(profileData(d));
  if (d.state !== current) { current = d.state; loadHistory(d.cell); }
  if (d.container_id !== shownContainer) { shownContainer = d.container_id; fillContainers(d.container_id); }
}

/** The container's end correction as pours taught it, or the open rim's. */
function endCorrection(e) {
  if (!e) return "β 0.6 r (open rim, not learnt yet)";
  const beta = e.beta > 0 ? `β ${fmt(e.beta, 3)} r` : `${fmt(e.offset_mm)} mm`;
  return `${beta} ± ${fmt(e.std_mm)} mm, ${e.pours} pour${e.pours === 1 ? "" : "s"}`;
}

async function resetCalibration() {
  const id = shownContainer;
  if (!id) { $("result").textContent = "no container in the cell"; return; }
  const r = await fetch(`/api/containers/${encodeURIComponent(id)}/calibration`, { method: "DELETE", headers: headers(false) });
  const j = await r.json().catch(() => ({}));
  $("result").textContent = r.ok ? `calibration of ${id} ${j.reset ? "reset" : "was not learnt yet"}` : `refused (${r.status}): ${j.error}`;
}

async function loadHistory(cell) {
  const r = await fetch(`/api/cells/${encodeURIComponent(cell)}/pours?limit=20`, { headers: headers(false) });
  if (!r.ok) return;
  const rows = await r.json();
  $("history").tBodies[0].innerHTML = rows.map((p) => `<tr>
    <td><a href="${reportHref(p)}">${new Date(p.ended_ns / 1e6).toLocaleTimeString()}</a></td><td title="${esc(p.fault_reason || "")}">${esc(p.outcome)}${p.stop_cause ? `<div class="muted">${esc(p.stop_cause)}</div>` : ""}</td>
    <td>${fmt(p.target_h_air_mm)}</td><td>${fmt(p.final_h_air_mm)}</td>
    <td>${fmt(p.estimated_volume_ml, 0)}</td><td>${fmt(p.scale_volume_ml, 0)}</td><td>${fmt(p.duration_s)}</td></tr>`).join("");
}

/** The report page of a pour-log row. */
function reportHref(p) {
  const cell = p.cell.split("/").pop();
  return `report.html?cell=${encodeURIComponent(cell)}&pour=${p.pour_id}&started_ns=${p.started_ns}`;
}

async function act(cell, path, method, body) {
  const r = await fetch(`/api/cells/${encodeURIComponent(cell)}/${path}`, {
    method, headers: headers(!!body), body: body ? JSON.stringify(body) : undefined,
  });
  const j = await r.json().catch(() => ({}));
  const what = path === "container" ? `container ${body.container}` : `target ${fmt(j.target_h_air_mm)} mm`;
  $("result").textContent = r.ok ? `accepted: ${j.state}, ${what}` : `refused (${r.status}): ${j.error}`;
}

let catalogue = null;

/** Fills the container choice from the catalogue (once) and shows the cell's. */
async function fillContainers(selected) {
  if (!catalogue) {
    const r = await fetch("/api/containers", { headers: headers(false) });
    catalogue = r.ok ? await r.json() : [];
    $("container-choice").innerHTML = catalogue.map((c) =>
      `<option value="${c.id}">${c.id}: ${c.name} (${fmt(c.volume_ml, 0)} ml)</option>`).join("");
  }
  if (selected) $("container-choice").value = selected;
}

function showCell(cell) {
  $("overview").hidden = true;
  $("cell").hidden = false;
  series = [[], [], [], [], [], [], []];
  ftSeries = [[], [], [], [], []];
  current = null;
  shownContainer = undefined;
  if (!hChart) makeCharts();
  hChart.setData(series);
  $("target-form").onsubmit = (e) => {
    e.preventDefault();
    const body = { [$("target-unit").value]: Number($("target-value").value), start: $("target-start").checked };
    act(cell, "target", "PUT", body);
  };
  $("container-form").onsubmit = (e) => {
    e.preventDefault();
    act(cell, "container", "PUT", { container: $("container-choice").value });
  };
  $("calibration-reset").onclick = resetCalibration;
  fillContainers(null);
  document.querySelectorAll("[data-action]").forEach((b) => { b.onclick = () => act(cell, b.dataset.action, "POST"); });
  listen(`/api/cells/${encodeURIComponent(cell)}/events`, "cell", onCell);
}

function route() {
  const m = location.hash.match(/^#\/cell\/(.+)$/);
  if (m) showCell(decodeURIComponent(m[1])); else showOverview();
}
window.addEventListener("hashchange", route);
// After every script (overview.js too) has run.
window.addEventListener("DOMContentLoaded", () => signIn().finally(route));
