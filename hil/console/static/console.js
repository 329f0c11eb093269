// The operator console's page: station panel, program, recording, meters, scope (uPlot).
// The server sends, ~30 times a second, the envelope of every signal over the control samples
// since the last update (so every sample reaches the screen as its bucket's envelope; a new
// bucket after samples the console lost) and the station's view; the page sends the operator's
// actions. SI arrives; kN, bar, mm are shown.
"use strict";

const WINDOW_S = 10;               // the scope's visible time span
const KEEP_POINTS = 20000;         // points kept per signal (2 per bucket, 3 after a gap)
const DEFAULT_SHOWN = ["f_ref", "f_feedback", "f_error"];
const COLORS = {f_ref: "#1d3557", f_feedback: "#e63946", f_error: "#f4a261", u_v: "#2a9d8f", x_v: "#8ab17d",
                p_a: "#6a4c93", p_b: "#1982c4", p_s: "#8d99ae", x_p: "#ff595e"};

const stats = {updates: 0, buckets: 0, samples: 0, rate: 0, lastView: null, errors: [], scopePoints: 0};
window.consoleStats = stats;

let ws, hello, plot, paused = false;
let times = [];
const series = {};
const shown = new Set(DEFAULT_SHOWN);

function $(id) { return document.getElementById(id); }
function send(obj) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(obj)); }
function fmt(x, digits = 3) { return x === null || x === undefined ? "-" : Number(x).toFixed(digits); }
function scaled(name, x) { return x === null || x === undefined ? null : x * hello.units[name][1]; }

function connect() {
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { $("link").textContent = "connected"; };
  ws.onclose = () => { $("link").textContent = "disconnected: reconnecting..."; setTimeout(connect, 1000); };
  ws.onmessage = (event) => {
    const msg = JSON.parse(event.data);
    if (msg.hello) { start(msg.hello); return; }
    if (msg.error) { $("message").textContent = msg.error; stats.errors.push(msg.error); return; }
    update(msg);
  };
}

function start(h) {
  hello = h;
  const picks = $("signal-picks");
  picks.innerHTML = "";
  for (const name of h.signals) {
    series[name] = series[name] || [];
    const label = document.createElement("label");
    label.innerHTML = `<input type="checkbox" data-signal="${name}" ${shown.has(name) ? "checked" : ""}> ` +
      `${name} [${h.units[name][0]}]`;
    picks.appendChild(label);
  }
  picks.querySelectorAll("input").forEach((box) => box.addEventListener("change", () => {
    box.checked ? shown.add(box.dataset.signal) : shown.delete(box.dataset.signal);
    makePlot();
  }));
  const select = $("program");
  select.onchange = () => showParameters(select.value);
  select.innerHTML = "";
  for (const [id, name] of Object.entries(h.programs)) {
    const option = document.createElement("option");
    option.value = id; option.textContent = `${id}: ${name}`;
    select.appendChild(option);
  }
  showParameters(select.value);
  $("sim-panel").hidden = h.sim_faults.length === 0;
  $("sim-fault").innerHTML = h.sim_faults.map((f) => `<option value="${f}">${f}</option>`).join("");
  makePlot();
}

const PARAMETER_UNITS = {amplitude: "kN", offset: "kN", frequency: "Hz"};

function showParameters(id) {
  // The program's [parameters] with its own values; what the operator changes is sent at Start.
  const box = $("parameters");
  box.innerHTML = "";
  for (const [name, value] of Object.entries((hello.parameters || {})[id] || {})) {
    box.insertAdjacentHTML("beforeend", `<label>${name} <input class="parameter" data-name="${name}" ` +
      `id="parameter-${name}" type="number" step="any" value="${value}" size="6"> ${PARAMETER_UNITS[name]}</label> `);
  }
}

function yRange(u, lo, hi) {
  if (lo === null || hi === null || !isFinite(lo) || !isFinite(hi)) return [-1, 1];
  const mid = (lo + hi) / 2, half = Math.max(0.525 * (hi - lo), 0.5);
  return [mid - half, mid + half];
}

function makePlot() {
  const names = hello.signals.filter((n) => shown.has(n));
  const opts = {
    width: Math.max(600, $("scope-panel").clientWidth - 30), height: 320,
    // y: at least one unit (kN, bar, mm) tall, so that a trace at rest does not get axis labels
    // that all read "0"
    scales: {x: {time: false}, y: {range: yRange}},
    // no line across a gap: samples lost, or a signal with no value (no command seen, no status yet)
    series: [{label: "t [s]"}, ...names.map((n) => ({label: `${n} [${hello.units[n][0]}]`, stroke: COLORS[n],
                                                      width: 1.2, spanGaps: false}))],
    axes: [{label: "t [s]"}, {}],
    cursor: {drag: {x: true, y: false}},   // drag to zoom; double-click to zoom out
  };
  if (plot) plot.destroy();
  plot = new uPlot(opts, [times, ...names.map((n) => series[n])], $("scope"));
  plot.shownNames = names;
}

function addBucket(b) {
  // Two points per bucket, at its first and last sample: the extreme the signal reached first,
  // then the other (min then max while it rises, max then min while it falls). After lost
  // samples, a null point first: uPlot breaks the line there.
  if (b.gap_before && times.length > 0) {
    times.push(b.t0);
    for (const name of hello.signals) series[name].push(null);
  }
  times.push(b.t0, b.t1);
  for (const name of hello.signals) {
    series[name].push(scaled(name, b.first[name]), scaled(name, b.second[name]));
  }
  if (times.length > KEEP_POINTS) {
    const drop = times.length - KEEP_POINTS;
    times.splice(0, drop);
    for (const name of hello.signals) series[name].splice(0, drop);
  }
  stats.buckets += 1;
}

function redraw() {
  if (!plot || paused || times.length === 0) return;
  const names = plot.shownNames;
  plot.setData([times, ...names.map((n) => series[n])], false);
  const t1 = times[times.length - 1];
  plot.setScale("x", {min: Math.max(times[0], t1 - WINDOW_S), max: t1});
  stats.scopePoints = times.length;
}

function update(msg) {
  stats.updates += 1;
  for (const b of msg.scope || []) addBucket(b);
  const v = msg.view;
  stats.lastView = v;
  stats.samples = v.samples;
  $("lost").textContent = v.samples_lost ? `${v.samples_lost} samples lost (gaps in the trace)` : "";
  $("state").textContent = v.state;
  if (document.activeElement !== $("law")) $("law").value = v.law;
  $("hydraulics").textContent = v.hydraulics;
  $("supply").textContent = v.supply_bar === null ? "-" : `${v.supply_bar.toFixed(1)} bar`;
  $("first-out").textContent = v.first_out;
  $("trip-action").textContent = v.trip_action;
  $("detectors").textContent = v.active_detectors.join(", ") || "none";
  $("invalid").textContent = v.invalid_sensors.join(", ") || "none";
  $("refused").textContent = v.refused;
  $("interlock").classList.toggle("lit", v.fault_latched);
  $("reset").disabled = !v.reset_allowed;
  if (v.message) $("message").textContent = v.message;
  for (const level of ["off", "low", "high"]) $(`power-${level}`).classList.toggle("on", v.requests.power === level);
  $("enable").classList.toggle("on", v.requests.enable);
  const p = v.program;
  $("program-state").textContent = p ? `${p.state} (id ${p.id})` : "-";
  $("cycles").textContent = p ? p.cycles : 0;
  $("time-left").textContent = p ? (p.time_left_s === 65535 ? "endless" : `${p.time_left_s} s`) : "-";
  $("corrections").textContent = v.corrections || "none";
  const m = v.meter, k = hello.units[m.signal][1];
  $("meter-signal").textContent = `${m.signal} [${hello.units[m.signal][0]}]`;
  for (const key of ["current", "min", "max", "peak", "valley", "mean", "amplitude"]) {
    $(`m-${key}`).textContent = m[key] === null ? "-" : fmt(m[key] * k);
  }
  $("m-cycles").textContent = m.cycles;
  const rec = msg.recording;
  $("record-file").textContent = rec.on ? `recording ${rec.file}` : (rec.file ? `off (last: ${rec.file})` : "off");
  $("setup").checked = v.requests.setup_mode;
  $("setpoint").disabled = $("apply-setpoint").disabled = !v.requests.setup_mode;
}

function exportCsv() {
  const [x0, x1] = [plot.scales.x.min, plot.scales.x.max];
  const names = plot.shownNames;
  const lines = [["t_s", ...names.map((n) => `${n}_${hello.units[n][0]}`)].join(",")];
  times.forEach((t, i) => {
    if (t >= x0 && t <= x1) lines.push([t, ...names.map((n) => series[n][i] ?? "")].join(","));
  });
  download(new Blob([lines.join("\n") + "\n"], {type: "text/csv"}), "scope.csv");
  return lines.length - 1;
}

function exportPng() {
  const canvas = $("scope").querySelector("canvas");
  canvas.toBlob((blob) => download(blob, "scope.png"));
}

function download(blob, name) {
  const a = document.createElement("a");
  a.href = URL.createObjectURL(blob); a.download = name; a.click();
  setTimeout(() => URL.revokeObjectURL(a.href), 1000);
}

document.addEventListener("click", (event) => {
  const b = event.target.closest("button[data-action]");
  if (!b) return;
  $("message").textContent = "";
  const msg = {action: b.dataset.action};
  if (b.dataset.level) msg.level = b.dataset.level;
  if (msg.action === "start") {
    msg.program_id = Number($("program").value);
    const own = (hello.parameters || {})[$("program").value] || {};
    const set = {};
    document.querySelectorAll("input.parameter").forEach((box) => {
      if (Number(box.value) !== own[box.dataset.name]) set[box.dataset.name] = Number(box.value);
    });
    if (Object.keys(set).length) msg.parameters = set;
  }
  send(msg);
});
$("law").onchange = (e) => send({action: "law", law: e.target.value});
$("inject").onclick = () => send({action: "inject", fault: $("sim-fault").value});
$("record-on").onclick = () => send({action: "record", on: true});
$("record-off").onclick = () => send({action: "record", on: false});
$("setup").onchange = (e) => {
  if (e.target.checked && !confirm("Enter set-up mode? The set point slider commands the actuator directly.")) {
    e.target.checked = false; return;
  }
  send({action: "setup_mode", on: e.target.checked});
};
$("setpoint").oninput = (e) => { $("setpoint-value").textContent = `${Number(e.target.value).toFixed(1)} kN`; };
$("apply-setpoint").onclick = () => send({action: "setpoint", kn: Number($("setpoint").value)});
$("pause").onclick = () => { paused = !paused; $("pause").textContent = paused ? "Run" : "Pause"; };
$("export-csv").onclick = () => { stats.exportedRows = exportCsv(); };
$("export-png").onclick = exportPng;

// Display updates per second, measured over the last second.
let lastCount = 0;
setInterval(() => { stats.rate = stats.updates - lastCount; lastCount = stats.updates;
                    $("rate").textContent = `${stats.rate} updates/s`; }, 1000);
(function frame() { redraw(); requestAnimationFrame(frame); })();
connect();
