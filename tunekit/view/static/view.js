// tunekit view: the page's state from /api/state, kept current by the /api/events stream, drawn with plotly.js.
// Read-only: the page only ever GETs.
"use strict";

const S = {
  seq: 0, meta: {}, status: { state: "waiting" }, positions: null, sweep: null, sweepCount: 0, sweepSteps: [],
  steps: { step: [], margin_db: [], worst_return_loss_db: [] },
  episodes: { episode: [], env_steps: [], steps: [], return: [], success: [], final_return_loss_db: [] },
  tests: { test: [], episode: [], env_steps: [], success_rate: [], mean_steps: [], mean_steps_all: [] },
  units: [], dropped: 0, replay: null, playing: null, sweepsDrawn: 0,
};
const CONFIG = { displaylogo: false, responsive: true, displayModeBar: "hover" };
const dirty = new Set();
let frame = null;
let source = null;
const $ = (id) => document.getElementById(id);
const fmt = (v, digits = 2, sign = false) =>
  (typeof v === "number" && isFinite(v)) ? (sign && v >= 0 ? "+" : "") + v.toFixed(digits) : "n/a";

function mark(...parts) {
  parts.forEach((p) => dirty.add(p));
  if (frame === null) frame = requestAnimationFrame(render);
}

async function load() {
  const response = await fetch("/api/state", { cache: "no-store" });
  const state = await response.json();
  S.seq = state.seq; S.meta = state.meta || {}; S.status = state.status || {}; S.positions = state.positions;
  S.sweep = state.sweep; S.sweepCount = state.sweep_count; S.sweepSteps = state.sweep_steps || [];
  S.steps = state.steps; S.episodes = state.episodes; S.tests = state.tests; S.units = state.units || [];
  S.dropped = state.dropped || 0;
  if (S.sweep) S.sweepsDrawn += 1;
  mark("all");
  connect();
}

function connect() {
  if (source) source.close();
  source = new EventSource("/api/events?after=" + S.seq);
  source.onopen = () => { $("connection").textContent = "live"; $("connection").className = "badge live"; };
  source.onerror = () => { $("connection").textContent = "reconnecting"; $("connection").className = "badge lost"; };
  source.addEventListener("reset", () => { source.close(); load(); });
  source.onmessage = (message) => handle(JSON.parse(message.data));
}

function push(columns, row) {
  for (const key of Object.keys(columns)) columns[key].push(row[key] === undefined ? null : row[key]);
}

function handle(event) {
  S.seq = event.seq;
  switch (event.type) {
    case "meta":
      S.meta = event.meta; S.status = event.status || S.status;
      if (event.reset) {
        S.steps = event.steps; S.sweep = null; S.sweepCount = 0; S.sweepSteps = []; S.positions = null; S.replay = null;
      }
      mark("all");
      break;
    case "sweep":
      S.sweepCount = event.sweep_count;
      S.sweepSteps.push(event.sweep.step === undefined ? null : event.sweep.step);
      if (event.sweep.positions) S.positions = event.sweep.positions;
      if (event.sweep.trace) { S.sweep = event.sweep; S.sweepsDrawn += 1; }
      mark("trace", "screws", "summary", "replay");
      break;
    case "step": {
      const row = event.step;
      const steps = S.steps.step;
      if (!steps.length || row.step > steps[steps.length - 1]) push(S.steps, row);
      if (S.sweepSteps.length && S.sweepSteps[S.sweepSteps.length - 1] === null) S.sweepSteps[S.sweepSteps.length - 1] = row.step;
      if (row.positions) S.positions = row.positions;
      mark("steps", "summary", "screws");
      break;
    }
    case "row":
      push(event.row.type === "test" ? S.tests : S.episodes, event.row);
      mark(event.row.type === "test" ? "tests" : "train", "summary");
      break;
    case "unit":
      S.units = S.units.filter((u) => u.serial !== event.unit.serial).concat([event.unit]);
      mark("units");
      break;
    case "status":
      S.status = event.status;
      mark("summary", "replay");
      break;
    case "dropped":
      S.dropped = event.dropped;
      mark("summary");
      break;
  }
}

function render() {
  frame = null;
  const all = dirty.has("all");
  if (all || dirty.has("summary")) drawSummary();
  if (all || dirty.has("trace")) drawTrace(S.replay === null ? S.sweep : S.replaySweep);
  if (all || dirty.has("screws")) drawScrews();
  if (all || dirty.has("steps")) drawSteps();
  if (all || dirty.has("train")) drawTraining();
  if (all || dirty.has("tests")) drawTests();
  if (all || dirty.has("units")) drawUnits();
  if (all || dirty.has("replay")) drawReplay();
  dirty.clear();
}

function spec() { return S.meta.spec || null; }

function drawSummary() {
  const m = S.meta;
  $("title").textContent = (m.kind === "train" ? "training " : m.kind === "apply" ? "tuning " : "") + (m.title || m.out || m.run || "tunekit view");
  const state = S.status.state || S.status.status || "waiting";
  $("status").textContent = state;
  $("status").className = ["tuned", "completed", "verified"].includes(state) ? "good" :
    ["fault", "budget", "error", "interrupted", "refused"].includes(state) ? "bad" : "";
  const steps = S.steps.step;
  if (m.kind === "train") {
    const n = S.episodes.episode.length ? S.episodes.episode[S.episodes.episode.length - 1] : 0;
    const envSteps = S.episodes.env_steps.length ? S.episodes.env_steps[S.episodes.env_steps.length - 1] : 0;
    $("step-count").textContent = `episode ${n}, env step ${envSteps}` + (m.total ? ` of ${m.total} ${m.unit || ""}` : "");
  } else {
    const last = steps.length ? steps[steps.length - 1] : (S.sweep && S.sweep.step) || 0;
    $("step-count").textContent = `step ${last}` + (m.budget ? ` / ${m.budget}` : "");
  }
  const shown = S.replay === null ? S.sweep : S.replaySweep;
  $("margin").textContent = shown ? fmt(shown.margin_db, 2, true) + " dB" : "n/a";
  $("worst").textContent = shown ? fmt(shown.worst_return_loss_db, 2) + " dB" : "n/a";
  $("sweeps").textContent = `${S.sweepCount} sweeps`;
  const text = S.status.text || (S.status.error && S.status.error.message) || "";
  $("message").hidden = !text; $("message").textContent = text;
  $("dropped").hidden = !S.dropped;
  $("dropped").textContent = `${S.dropped} updates were dropped on the way to this page (the run's files hold them all)`;
  document.body.dataset.sweepsDrawn = S.sweepsDrawn;
}

const base = { margin: { l: 55, r: 15, t: 35, b: 40 }, font: { size: 11 }, showlegend: true, legend: { orientation: "h", y: -0.2 } };

function drawTrace(sweep) {
  const traces = [];
  const sp = spec();
  const shapes = [];
  let low = -40;
  if (sweep && sweep.trace) {
    const t = sweep.trace;
    traces.push({ x: t.f_mhz, y: t.s11_db, name: "S11", mode: "lines", line: { color: "#1f77b4", width: 2 } });
    if (t.s21_db) traces.push({ x: t.f_mhz, y: t.s21_db, name: "S21", mode: "lines", line: { color: "#7f7f7f", width: 1.5 } });
    if (t.worst) {
      traces.push({ x: [t.worst.f_mhz], y: [t.worst.db], name: "worst in-band", mode: "markers+text",
        text: [`${fmt(t.worst.db, 2)} dB @ ${fmt(t.worst.f_mhz, 2)} MHz`], textposition: "top center",
        marker: { color: "#d62728", size: 11, symbol: "x" } });
    }
    low = Math.min(low, Math.min(...t.s11_db.filter((v) => v !== null)) - 3);
  }
  if (sp) {
    const [f1, f2] = sp.passband_mhz;
    traces.push({ x: [f1, f2], y: [-sp.return_loss_db, -sp.return_loss_db], name: "spec mask", mode: "lines",
      line: { color: "#000", width: 3 } });
    shapes.push({ type: "rect", x0: f1, x1: f2, y0: -sp.return_loss_db, y1: 2, fillcolor: "rgba(214,39,40,0.08)", line: { width: 0 } });
  }
  let title = "S11 / S21, dB";
  if (sweep) title += S.replay === null ? (sweep.verification ? " (verification sweep)" : "") : ` (replay: sweep ${sweep.index + 1})`;
  Plotly.react("s11-plot", traces, { ...base, title: { text: title }, shapes,
    xaxis: { title: { text: "MHz" } }, yaxis: { title: { text: "dB" }, range: [Math.max(low, -120), 2] } },
    CONFIG);
}

function drawScrews() {
  const m = S.meta;
  const names = m.screw_names || (S.positions ? S.positions.map((_, i) => `screw ${i + 1}`) : []);
  const traces = [];
  if (S.positions) traces.push({ x: names, y: S.positions, type: "bar", name: "position", marker: { color: "#2ca02c" } });
  const lows = m.screw_low, highs = m.screw_high;
  if (lows && highs && names.length) {
    const per = (v) => Array.isArray(v) ? v : names.map(() => v);
    traces.push({ x: names, y: per(lows), name: "soft limits", mode: "markers", marker: { symbol: "line-ew-open", size: 30, color: "#d62728", line: { width: 3 } } });
    traces.push({ x: names, y: per(highs), name: "soft limits", mode: "markers", showlegend: false, marker: { symbol: "line-ew-open", size: 30, color: "#d62728", line: { width: 3 } } });
  }
  Plotly.react("screws-plot", traces, { ...base, title: { text: "screw positions against soft limits" },
    yaxis: { title: { text: "normalised screw units" } } }, CONFIG);
}

function drawSteps() {
  const sp = spec();
  const traces = [{ x: S.steps.step, y: S.steps.worst_return_loss_db, name: "worst in-band return loss", mode: "lines+markers",
    line: { color: "#1f77b4" } }];
  if (sp && S.steps.step.length) {
    const x = [Math.min(...S.steps.step), Math.max(...S.steps.step)];
    traces.push({ x, y: [sp.return_loss_db, sp.return_loss_db], name: "spec", mode: "lines", line: { color: "#000", dash: "dash" } });
  }
  if (S.replay !== null && S.replaySweep && S.replaySweep.step !== undefined && S.replaySweep.step !== null) {
    const i = S.steps.step.indexOf(S.replaySweep.step);
    if (i >= 0) traces.push({ x: [S.replaySweep.step], y: [S.steps.worst_return_loss_db[i]], name: "replay", mode: "markers",
      marker: { size: 12, color: "#ff7f0e" } });
  }
  Plotly.react("steps-plot", traces, { ...base, title: { text: "return loss per step, dB" }, xaxis: { title: { text: "step" } } },
    CONFIG);
}

function rolling(values, window) {
  const out = []; let sum = 0; const q = [];
  for (const v of values) { const x = Number(v) || 0; q.push(x); sum += x; if (q.length > window) sum -= q.shift(); out.push(sum / q.length); }
  return out;
}

function drawTraining() {
  const e = S.episodes;
  const show = S.meta.kind === "train" || e.episode.length > 0;
  $("train-plot").hidden = !show;
  if (!show) return;
  const w = Math.max(1, Math.min(100, Math.round(e.episode.length / 20)));
  Plotly.react("train-plot", [
    { x: e.env_steps, y: rolling(e.steps, w), name: `episode steps (mean of ${w})`, mode: "lines" },
    { x: e.env_steps, y: rolling(e.success, w).map((v) => 100 * v), name: "training success %", mode: "lines", yaxis: "y2" },
  ], { ...base, title: { text: "training curves" }, xaxis: { title: { text: "env steps" } },
    yaxis: { title: { text: "steps" } }, yaxis2: { title: { text: "%" }, overlaying: "y", side: "right", range: [0, 100] } },
  CONFIG);
}

function drawTests() {
  const t = S.tests;
  const show = S.meta.kind === "train" || t.test.length > 0;
  $("tests-plot").hidden = !show;
  if (!show) return;
  Plotly.react("tests-plot", [
    { x: t.env_steps, y: t.success_rate.map((v) => 100 * v), name: "test success %", mode: "lines+markers" },
    { x: t.env_steps, y: t.mean_steps_all, name: "test mean steps", mode: "lines+markers", yaxis: "y2" },
  ], { ...base, title: { text: "periodic tests" }, xaxis: { title: { text: "env steps" } },
    yaxis: { title: { text: "%" }, range: [0, 105] }, yaxis2: { title: { text: "steps" }, overlaying: "y", side: "right" } },
  CONFIG);
}

function drawUnits() {
  $("units").hidden = !S.units.length && !S.meta.production;
  const body = $("units-table").querySelector("tbody");
  body.replaceChildren(...S.units.map((u) => {
    const tr = document.createElement("tr");
    tr.className = u.passed ? "pass" : "fail";
    for (const v of [u.index + 1, u.serial, u.passed ? "PASS" : "FAIL", fmt(u.worst_return_loss_db), u.steps, u.moves, fmt(u.seconds, 1)]) {
      const td = document.createElement("td"); td.textContent = v; tr.appendChild(td);
    }
    return tr;
  }));
  const passed = S.units.filter((u) => u.passed).length;
  $("yield").textContent = S.units.length ? `yield ${passed} / ${S.units.length}` : "";
}

function drawReplay() {
  const running = (S.status.state || "") === "running";
  $("replay").hidden = S.sweepCount < 2 || (running && S.replay === null);
  const slider = $("replay-slider");
  slider.max = Math.max(0, S.sweepCount - 1);
  if (S.replay === null) slider.value = slider.max;
  const i = S.replay === null ? S.sweepCount - 1 : S.replay;
  const step = S.sweepSteps[i];
  $("replay-label").textContent = `sweep ${i + 1} of ${S.sweepCount}` + (step !== null && step !== undefined ? ` (step ${step})` : "");
}

async function showSweep(index) {
  index = Math.max(0, Math.min(S.sweepCount - 1, index));
  S.replay = index;
  const response = await fetch(`/api/sweep?index=${index}`, { cache: "no-store" });
  if (!response.ok) {
    const text = response.status === 404 ? `sweep ${index + 1} is no longer kept in memory; open the folder with tunekit view` :
      ((await response.json()).error || response.statusText);
    S.status = { ...S.status, text }; mark("summary");
    return;
  }
  S.replaySweep = await response.json();
  S.replay = index;
  mark("trace", "summary", "steps", "replay");
}

function play() {
  if (S.playing) { clearInterval(S.playing); S.playing = null; $("replay-play").textContent = "play"; return; }
  if (S.replay === null || S.replay >= S.sweepCount - 1) S.replay = -1;
  $("replay-play").textContent = "pause";
  S.playing = setInterval(() => {
    if (S.replay >= S.sweepCount - 1) { play(); return; }
    showSweep(S.replay + 1);
  }, 200);
}

window.addEventListener("DOMContentLoaded", () => {
  $("replay-slider").addEventListener("input", (e) => showSweep(Number(e.target.value)));
  $("replay-prev").addEventListener("click", () => showSweep((S.replay === null ? S.sweepCount - 1 : S.replay) - 1));
  $("replay-next").addEventListener("click", () => showSweep((S.replay === null ? S.sweepCount - 1 : S.replay) + 1));
  $("replay-live").addEventListener("click", () => { S.replay = null; S.replaySweep = null; mark("all"); });
  $("replay-play").addEventListener("click", play);
  load();
});
