// One finished pour's report: its course (estimate with its band, raw,
// scale, target, the stop), its reconstructed profile against the known
// one, and its errors; the same as JSON and CSV.
"use strict";

const $ = (id) => document.getElementById(id);
const esc = (s) => String(s).replace(/[&<>"']/g, (ch) => `&#${ch.charCodeAt(0)};`);
const fmt = (v, d = 1) => (v === null || v === undefined ? "–" : Number(v).toFixed(d));

const q = new URLSearchParams(location.search);
const cell = q.get("cell") || "", pour = q.get("pour") || "";
const started = q.get("started_ns");
const base = `/api/cells/${encodeURIComponent(cell)}/pours/${encodeURIComponent(pour)}`;
const sel = started ? `?started_ns=${encodeURIComponent(started)}` : "";
$("json").href = base + sel;
$("csv").href = `${base}/course.csv${sel}`;
$("back").href = `./#/cell/${encodeURIComponent(cell)}`;

function headers() {
  const t = localStorage.getItem("pour-token");
  return t ? { authorization: "Bearer " + t } : {};
}

/** A vertical line at the stop, drawn over the course. */
function stopLine(stopS) {
  return { hooks: { draw: [(u) => {
    if (stopS == null) return;
    const x = u.valToPos(stopS, "x", true), c = u.ctx;
    c.save(); c.strokeStyle = "#c93c37"; c.setLineDash([4, 4]); c.beginPath();
    c.moveTo(x, u.bbox.top); c.lineTo(x, u.bbox.top + u.bbox.height); c.stroke();
    c.fillStyle = "#c93c37"; c.fillText("stop", x + 4, u.bbox.top + 12); c.restore();
  }] } };
}

/** uPlot draws at a fixed size: the chart follows its panel's width. */
function follow(chart, id, min) {
  new ResizeObserver(() => {
    const w = Math.max(min, $(id).clientWidth);
    if (w !== chart.width) chart.setSize({ width: w, height: chart.height });
  }).observe($(id));
}

function courseChart(p) {
  const pts = p.course || [];
  const t = pts.map((x) => x[0]);
  const est = pts.map((x) => (x[2] > 0 ? x[1] : null)); // before the flow: a guess, not drawn
  const band = (s) => pts.map((x) => (x[2] > 0 ? x[1] + s * 2 * x[2] : null));
  const data = [t, est, pts.map((x) => x[3]), pts.map((x) => x[4]), t.map(() => p.target_h_air_mm), band(1), band(-1)];
  const chart = new uPlot({
    width: Math.max(320, $("chart-course").clientWidth), height: 320,
    scales: { x: { time: false }, y: { auto: true } },
    axes: [{ label: "s since the start" }, { label: "H_a (mm)" }],
    series: [{ label: "t" }, { label: "estimate", stroke: "#1f6feb", width: 2 }, { label: "raw", stroke: "#9db8e8" },
      { label: "scale", stroke: "#2d8a4e", width: 2 }, { label: "target", stroke: "#c93c37", dash: [2, 3] },
      { label: "+2σ", stroke: "rgba(31,111,235,0.25)" }, { label: "−2σ", stroke: "rgba(31,111,235,0.25)" }],
    bands: [{ series: [5, 6], fill: "rgba(31,111,235,0.12)" }],
    plugins: [stopLine(p.stop_s)],
  }, data, $("chart-course"));
  follow(chart, "chart-course", 320);
}

function profileChart(known, fit) {
  const hs = [...new Set([...known.map((k) => k[0]), ...fit.map((f) => f[0])])].sort((a, b) => a - b);
  const at = (pts) => (h) => {
    for (let i = 1; i < pts.length; i++) {
      if (h >= pts[i - 1][0] && h <= pts[i][0]) {
        const [h0, r0] = pts[i - 1], [h1, r1] = pts[i];
        return r0 + (r1 - r0) * (h - h0) / (h1 - h0 || 1);
      }
    }
    return null;
  };
  const chart = new uPlot({
    width: Math.max(260, $("chart-profile").clientWidth), height: 320,
    scales: { x: { time: false }, y: { auto: true } },
    axes: [{ label: "height (mm)" }, { label: "radius (mm)" }],
    series: [{ label: "h" }, { label: "known", stroke: "#2d8a4e", width: 2 }, { label: "reconstructed", stroke: "#1f6feb", width: 2 }],
  }, [hs, hs.map(at(known)), hs.map(at(fit))], $("chart-profile"));
  follow(chart, "chart-profile", 260);
}

async function load() {
  const r = await fetch(base + sel, { headers: headers() });
  const j = await r.json().catch(() => ({}));
  if (!r.ok) { $("error").hidden = false; $("error").textContent = `no report (${r.status}): ${j.error || ""}`; return; }
  const p = j.pour;
  document.title = `Pour ${p.pour_id} of ${cell}`;
  $("title").textContent = `Pour ${p.pour_id} of ${cell}: ${p.outcome}`;
  const ended = new Date(p.ended_ns / 1e6);
  $("facts").innerHTML = [
    ["outcome", p.outcome], ["ended", ended.toLocaleString()], ["container", p.container_id || "unknown"],
    ["target", fmt(p.target_h_air_mm) + " mm"], ["final estimate", p.outcome === "done" ? fmt(p.final_h_air_mm) + " mm" : "–"],
    ["by the scale", p.scale_h_air_mm == null ? (p.scale_volume_ml == null ? "no scale" : "shape unknown") : fmt(p.scale_h_air_mm) + " mm"],
    ["error (scale)", p.h_air_error_mm == null ? "–" : fmt(p.h_air_error_mm) + " mm"],
    ["volume est. / scale", `${fmt(p.estimated_volume_ml, 0)} / ${fmt(p.scale_volume_ml, 0)} ml`],
    ["stopped by", p.stop_cause || "–"], ["stop at", p.stop_s == null ? "–" : fmt(p.stop_s) + " s"],
    ["stop latency", fmt(p.stop_latency_ms, 0) + " ms"], ["duration", fmt(p.duration_s) + " s"],
    ["profile error", p.profile_error_mm == null ? "–" : fmt(p.profile_error_mm) + " mm"],
    ["fault", p.fault_reason || "–"],
    ["acknowledged", p.acked_by ? `${p.acked_by}${p.ack_note ? ": " + p.ack_note : ""}` : (p.outcome === "done" ? "–" : "not yet")],
  ].map(([k, v]) => `<div><span class="muted">${k}</span><b>${esc(v)}</b></div>`).join("");
  courseChart(p);
  profileChart(j.known_profile || [], j.reconstructed_profile || []);
}
load();
