// The dashboard's behaviour: polls the REST API for cells and jobs, follows the selected job's
// Server-Sent Events, draws the traced edge against ground truth and the top view as inline SVG,
// refreshes the camera snapshot, and starts jobs with the bearer token from session storage.
// When the gateway guards reads, the page is opened as `/?access_token=<read token>`: it keeps
// that token for the tab and sends it with every read (a header on its fetches, the query of
// its event streams and download links, which cannot carry a header).
// Every failed request is shown in the error banner with its status and the API's message.
"use strict";

const POLL_MS = 2000;
const SNAPSHOT_MS = 3000;
const TOKEN_KEY = "edgetrace.token";
const READ_TOKEN_KEY = "edgetrace.read-token";
const SVG_NS = "http://www.w3.org/2000/svg";
const ANY_CELL = "any"; // a region job over every ready cell

const $ = (id) => document.getElementById(id);
const state = { cells: [], jobs: [], selectedJob: null, source: null, sourceJob: null, renderedResult: null };

// The token for reads, from the page's address (then taken out of it, so it is not left in the
// address bar and history) or from earlier in this tab; null when none was given.
const readToken = (() => {
  const url = new URL(location.href);
  const given = url.searchParams.get("access_token");
  if (given !== null) {
    sessionStorage.setItem(READ_TOKEN_KEY, given);
    url.searchParams.delete("access_token");
    history.replaceState(null, "", url.pathname + url.search + url.hash);
  }
  return sessionStorage.getItem(READ_TOKEN_KEY) || null;
})();

// The headers of a read: the read token, if there is one.
function readHeaders() {
  return readToken ? { authorization: "Bearer " + readToken } : {};
}

// A path to read with the read token in its query, for an EventSource or a link.
function withReadToken(path) {
  return readToken ? `${path}${path.includes("?") ? "&" : "?"}access_token=${encodeURIComponent(readToken)}` : path;
}

// ---- requests and errors ----

async function api(method, path, body) {
  const headers = method === "GET" ? readHeaders() : {};
  if (body !== undefined) headers["content-type"] = "application/json";
  const token = sessionStorage.getItem(TOKEN_KEY);
  if (method !== "GET" && token) headers["authorization"] = "Bearer " + token;
  let response;
  try {
    response = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
  } catch (e) {
    throw new Error(`${method} ${path}: the gateway did not answer (${e.message})`);
  }
  const text = await response.text();
  let json = null;
  try { json = text ? JSON.parse(text) : null; } catch (_) { /* not JSON: reported below */ }
  if (!response.ok) {
    const why = json && json.error ? json.error : text || response.statusText;
    const field = json && json.field ? ` (${json.field})` : "";
    throw new Error(`${method} ${path}: ${response.status} ${response.statusText}: ${why}${field}`);
  }
  return json;
}

function showError(message) {
  const banner = $("error");
  banner.textContent = message;
  banner.hidden = false;
}

function clearError() {
  $("error").hidden = true;
  $("error").textContent = "";
}

// ---- small helpers ----

function el(tag, attrs = {}, text) {
  const node = tag in SVG_TAGS ? document.createElementNS(SVG_NS, tag) : document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) node.setAttribute(k, v);
  if (text !== undefined) node.textContent = text;
  return node;
}
const SVG_TAGS = { svg: 1, polyline: 1, circle: 1, text: 1, line: 1, rect: 1, g: 1 };

function fmt(x, digits = 1) {
  return typeof x === "number" && isFinite(x) ? x.toFixed(digits) : "–";
}

function isTerminal(s) {
  return s === "succeeded" || s === "failed" || s === "cancelled";
}

// Position of a cell's base in world (x, y), when the cell describes itself.
function basePosition(cell) {
  const t = cell.info && cell.info.base_translation;
  return Array.isArray(t) && t.length >= 2 ? [t[0], t[1]] : null;
}

function robotText(cell) {
  const info = cell.info;
  if (!info) return "–";
  const base = info.mobile ? `mobile base (travel ${fmt(info.travel_m, 2)} m)` : "fixed base";
  const p = basePosition(cell);
  return `${info.robot_model} · ${base} at (${fmt(p[0], 2)}, ${fmt(p[1], 2)}) m · reach ${fmt(info.edge_reach_m, 2)} m`;
}

// ---- fleet ----

function renderCells() {
  const body = $("cells").tBodies[0];
  body.replaceChildren();
  for (const cell of state.cells) {
    const row = el("tr", { "data-cell": cell.id });
    row.append(el("td", { class: "mono" }, cell.id));
    row.append(el("td", { class: cell.ready ? "up" : "down" }, cell.ready ? "ready" : "not ready"));
    const services = el("td");
    for (const s of cell.services) {
      const age = s.last_message_age_s == null ? "" : ` ${fmt(s.last_message_age_s, 1)} s`;
      services.append(el("span", { class: s.up ? "up" : "down", title: s.up ? "up" : "down" }, `${s.up ? "●" : "○"} ${s.name}${age}`), el("br"));
    }
    row.append(services);
    row.append(el("td", {}, robotText(cell)));
    const job = cell.current_job ? cell.current_job.slice(0, 8) : "idle";
    row.append(el("td", { class: "mono" }, job + (cell.queued_jobs ? ` (+${cell.queued_jobs} queued)` : "")));
    body.append(row);
  }
  if (!state.cells.length) {
    const row = el("tr");
    row.append(el("td", { colspan: 5, class: "muted" }, "no cell on the bus"));
    body.append(row);
  }
  const select = $("cell");
  const chosen = select.value;
  const ids = state.cells.map((c) => c.id);
  if (ids.join() !== Array.from(select.options).map((o) => o.value).join()) {
    select.replaceChildren(...ids.map((id) => el("option", { value: id }, id)));
    if (ids.includes(chosen)) select.value = chosen;
  }
  const regionCells = $("region-cells");
  const options = [ANY_CELL, ...ids];
  if (options.join() !== Array.from(regionCells.options).map((o) => o.value).join()) {
    const selected = new Set(Array.from(regionCells.selectedOptions).map((o) => o.value));
    regionCells.replaceChildren(...options.map((id) => {
      const option = el("option", { value: id }, id === ANY_CELL ? "any ready cell" : id);
      option.selected = selected.has(id);
      return option;
    }));
  }
}

// Plots series into an SVG; with `axes.equal` x and y share one scale and the data is centred.
// Each series: {points: [[x, y], ...], cls, colour, width, dots, radius, circles: [[x, y, r]],
// labels: [text per point], label (legend)}.
function plot(svg, series, axes) {
  svg.replaceChildren();
  const all = series.flatMap((s) => s.points.concat((s.circles || []).flatMap(([x, y, r]) => [[x - r, y - r], [x + r, y + r]])));
  if (!all.length) {
    svg.append(el("text", { x: 200, y: 130, "text-anchor": "middle" }, axes.empty));
    return;
  }
  const W = 400, H = 260, pad = 30;
  let [x0, x1] = [Math.min(...all.map((p) => p[0])), Math.max(...all.map((p) => p[0]))];
  let [y0, y1] = [Math.min(...all.map((p) => p[1])), Math.max(...all.map((p) => p[1]))];
  if (!axes.equal) y0 = Math.min(y0, 0);
  const span = (a, b) => Math.max(b - a, 1e-6);
  let sx = (W - 2 * pad) / span(x0, x1), sy = (H - 2 * pad) / span(y0, y1);
  if (axes.equal) {
    sx = sy = Math.min(sx, sy);
    // Centre the data: widen the narrower range to fill the plot.
    const cx = (x0 + x1) / 2, cy = (y0 + y1) / 2;
    const hw = (W - 2 * pad) / sx / 2, hh = (H - 2 * pad) / sy / 2;
    [x0, x1, y0, y1] = [cx - hw, cx + hw, cy - hh, cy + hh];
  }
  const X = (x) => pad + (x - x0) * sx;
  const Y = (y) => H - pad - (y - y0) * sy;
  svg.append(el("line", { x1: pad, y1: H - pad, x2: W - pad, y2: H - pad, stroke: "#aab" }));
  svg.append(el("line", { x1: pad, y1: pad, x2: pad, y2: H - pad, stroke: "#aab" }));
  svg.append(el("text", { x: W / 2, y: H - 6, "text-anchor": "middle" }, axes.x));
  svg.append(el("text", { x: 4, y: 12 }, axes.y));
  svg.append(el("text", { x: pad, y: H - pad + 12, "text-anchor": "middle" }, axes.fmtX(x0)));
  svg.append(el("text", { x: W - pad, y: H - pad + 12, "text-anchor": "middle" }, axes.fmtX(x1)));
  svg.append(el("text", { x: pad - 3, y: H - pad, "text-anchor": "end" }, axes.fmtY(y0)));
  svg.append(el("text", { x: pad - 3, y: pad + 4, "text-anchor": "end" }, axes.fmtY(y1)));
  series.forEach((s, i) => {
    for (const [x, y, r] of s.circles || []) {
      svg.append(el("circle", { cx: X(x), cy: Y(y), r: r * sx, fill: "none", stroke: s.colour, "stroke-dasharray": "4 3" }));
    }
    if (s.points.length > 1 && !s.dots) {
      svg.append(el("polyline", {
        class: s.cls, fill: "none", stroke: s.colour, "stroke-width": s.width || 2,
        points: s.points.map((p) => `${X(p[0]).toFixed(1)},${Y(p[1]).toFixed(1)}`).join(" "),
      }));
    } else {
      s.points.forEach((p, j) => {
        svg.append(el("circle", { class: s.cls, cx: X(p[0]), cy: Y(p[1]), r: s.radius || 3, fill: s.colour }));
        if (s.labels) svg.append(el("text", { x: X(p[0]) + 8, y: Y(p[1]) - 6 }, s.labels[j]));
      });
    }
    if (s.label) {
      svg.append(el("rect", { x: W - pad - 120, y: pad + i * 14 - 8, width: 10, height: 4, fill: s.colour }));
      svg.append(el("text", { x: W - pad - 106, y: pad + i * 14 - 3 }, s.label));
    }
  });
}

// The two world axes along which `points` spread most, in axis order: the view that shows the
// shape of an edge best (a straight edge in plan is seen from the side).
function widestAxes(points) {
  const range = [0, 1, 2].map((k) => {
    const v = points.map((p) => p[k]);
    return v.length ? Math.max(...v) - Math.min(...v) : 0;
  });
  return [0, 1, 2].sort((a, b) => range[b] - range[a]).slice(0, 2).sort();
}

// The newest job that carries a result with points (the workpiece's true edge, the traced edge).
function latestResult() {
  return state.jobs.find((j) => j.result && (j.result.ground_truth_world || j.result.traced_points_world));
}

function renderTopView() {
  const job = latestResult();
  const truth = job && job.result.ground_truth_world ? job.result.ground_truth_world.map((p) => [p[0], p[1]]) : [];
  const bases = state.cells.map((c) => [c, basePosition(c)]).filter(([, p]) => p);
  const series = [{ points: truth, colour: "#888", width: 4, label: truth.length ? "workpiece edge" : "" }];
  if (bases.length) {
    series.push({
      points: bases.map(([, p]) => p), dots: true, radius: 5, colour: "#1f5fbf", label: "cell bases, reach",
      labels: bases.map(([c]) => c.id),
      circles: bases.map(([c]) => [c.info.shoulder[0], c.info.shoulder[1], c.info.edge_reach_m]),
    });
  }
  plot($("topview"), series, {
    equal: true, x: "x (m)", y: "y (m)", fmtX: (v) => fmt(v, 2), fmtY: (v) => fmt(v, 2),
    empty: "no cell pose or workpiece known yet",
  });
}

// ---- jobs ----

function renderJobs() {
  const body = $("jobs").tBodies[0];
  body.replaceChildren();
  for (const job of state.jobs) {
    const row = el("tr", { "data-job": job.id, class: job.id === state.selectedJob ? "selected" : "" });
    const part = job.parent ? `↳ part of ${job.parent.slice(0, 8)}` : "";
    row.append(el("td", { class: "mono", title: part || job.id }, (job.parent ? "↳ " : "") + job.id.slice(0, 8)));
    row.append(el("td", { class: "mono" }, job.kind === "fleet" ? `fleet: ${job.cell}` : job.cell));
    row.append(el("td", {}, job.mode));
    row.append(el("td", { class: "state-" + job.state }, job.state));
    row.append(el("td", {}, new Date(job.created_ms).toLocaleTimeString()));
    const a = job.result && job.result.accuracy;
    row.append(el("td", {}, a && typeof a.rms_mm === "number" ? `${fmt(a.rms_mm, 2)} mm / ${fmt(100 * a.coverage, 0)} %` : "–"));
    const files = el("td");
    if (job.result && job.result.points) {
      files.append(el("a", { href: withReadToken(`/v1/jobs/${job.id}/result.csv`) }, "csv"), " ", el("a", { href: withReadToken(`/v1/jobs/${job.id}/result.ply`) }, "ply"));
    }
    // Every ended cell job has a recording of its cell (MCAP: Foxglove, `edgetrace replay`).
    if (job.kind !== "fleet" && ["succeeded", "failed", "cancelled"].includes(job.state)) {
      files.append(" ", el("a", { href: withReadToken(`/v1/jobs/${job.id}/recording.mcap`), class: "recording" }, "recording"));
    }
    row.append(files);
    row.addEventListener("click", () => selectJob(job.id));
    body.append(row);
  }
  if (!state.jobs.length) {
    const row = el("tr");
    row.append(el("td", { colspan: 7, class: "muted" }, "no jobs yet"));
    body.append(row);
  }
}

function selectJob(id) {
  state.selectedJob = id;
  renderJobs();
  const job = state.jobs.find((j) => j.id === id);
  if (job) showJob(job);
}

// Shows a job in the live panel and, once it ended, its edge; follows its events while it runs.
function showJob(job) {
  $("live-job").textContent = job.id.slice(0, 8) + " on " + job.cell;
  setLiveState(job.state, job.error);
  if (job.progress) setProgress(job.progress);
  if (job.result) renderEdge(job);
  setCameraCell(job.cell);
  if (!isTerminal(job.state) && state.sourceJob !== job.id) follow(job.id);
}

function setLiveState(s, error) {
  const node = $("live-state");
  node.textContent = s;
  node.className = "state-" + s;
  $("live-message").textContent = error || "";
}

function setProgress(p) {
  $("live-phase").textContent = p.phase || "–";
  $("live-length").textContent = typeof p.traced_length_m === "number" ? `${fmt(1000 * p.traced_length_m, 0)} mm` : "–";
  const fraction = typeof p.fraction === "number" ? Math.max(0, Math.min(1, p.fraction)) : 0;
  $("live-bar").style.width = `${(100 * fraction).toFixed(1)}%`;
  if (p.message) $("live-message").textContent = p.message;
}

function follow(id) {
  if (state.source) state.source.close();
  state.sourceJob = id;
  const source = new EventSource(withReadToken(`/v1/jobs/${id}/events`));
  state.source = source;
  const data = (e) => JSON.parse(e.data);
  source.addEventListener("state", (e) => { if (state.selectedJob === id) setLiveState(data(e).state, data(e).error); });
  source.addEventListener("progress", (e) => { if (state.selectedJob === id) setProgress(data(e).progress); });
  source.addEventListener("result", (e) => {
    const job = data(e);
    source.close();
    state.source = null;
    state.sourceJob = null;
    if (state.selectedJob === id) {
      setLiveState(job.state, job.error);
      if (job.state === "succeeded") $("live-bar").style.width = "100%";
      renderEdge(job);
    }
    refresh();
  });
  source.onerror = () => {
    // The browser reconnects by itself; a closed stream after the result is expected.
    if (source.readyState === EventSource.CLOSED && state.sourceJob === id) showError(`the event stream of job ${id.slice(0, 8)} closed`);
  };
}

// ---- the traced edge against ground truth ----

function distanceToPolyline(p, line) {
  let best = Infinity;
  for (let i = 0; i + 1 < line.length; i++) {
    const a = line[i], b = line[i + 1];
    const ab = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    const ap = [p[0] - a[0], p[1] - a[1], p[2] - a[2]];
    const len2 = ab[0] ** 2 + ab[1] ** 2 + ab[2] ** 2;
    const t = len2 > 0 ? Math.max(0, Math.min(1, (ap[0] * ab[0] + ap[1] * ab[1] + ap[2] * ab[2]) / len2)) : 0;
    const d = Math.hypot(ap[0] - t * ab[0], ap[1] - t * ab[1], ap[2] - t * ab[2]);
    best = Math.min(best, d);
  }
  return best;
}

// The motion's figures of a result: tool speed, the tool axis's tilt and its angle to the surface
// normal (null when no normal was known), limit violations and base moves.
function motionText(r) {
  const deg = (x) => (typeof x === "number" ? `${fmt(x, 2)}°` : "–");
  const offNormal = r.mean_tool_axis_off_normal_deg === null ? "no normal known" : deg(r.mean_tool_axis_off_normal_deg);
  return `tool speed ${fmt(r.tool_speed_mm_s, 1)} mm/s · max tool tilt ${deg(r.max_tool_tilt_deg)} · ` +
    `mean tool axis off normal ${offNormal} · limit violations ${r.limit_violations ?? "–"} · base moves ${r.base_moves ?? "–"}`;
}

function renderEdge(job) {
  if (state.renderedResult === job.id + job.state) return;
  state.renderedResult = job.id + job.state;
  $("edge-plots").hidden = false;
  const r = job.result || {};
  const traced = r.traced_points_world || [];
  const truth = r.ground_truth_world || [];
  $("edge-job").textContent = job.id.slice(0, 8) + (r.scene ? " · " + r.scene : "");
  const a = r.accuracy;
  const acc = $("accuracy");
  const unc = r.uncertainty;
  const estimated = unc ? ` · estimated RMS ${fmt(unc.estimated_rms_mm, 2)} mm` : "";
  if (a && typeof a.rms_mm === "number") {
    acc.textContent = `RMS ${fmt(a.rms_mm, 2)} mm${estimated} · max ${fmt(a.max_mm, 2)} mm · coverage ${fmt(100 * a.coverage, 1)} % · ${traced.length} points` +
      (r.timing ? ` · ${fmt(r.timing.total_time_s, 1)} s` : "");
    acc.className = "";
  } else {
    acc.textContent = a && a.error ? `no accuracy: ${a.error}` : truth.length ? "no accuracy data" : `${traced.length} points traced; the scene has no ground truth${estimated}`;
    acc.className = "muted";
  }
  const warnings = $("uncertainty-warnings");
  warnings.replaceChildren(...((unc && unc.warnings) || []).map((w) => el("li", {}, w)));
  warnings.hidden = !warnings.children.length;
  $("motion").textContent = motionText(r);
  const [u, v] = widestAxes(truth.length ? truth : traced);
  const names = ["x (m)", "y (m)", "z (m)"];
  plot($("edge-plan"), [
    { points: truth.map((p) => [p[u], p[v]]), cls: "truth", colour: "#999", width: 5, label: "ground truth" },
    { points: traced.map((p) => [p[u], p[v]]), cls: "traced", colour: "#1f5fbf", width: 2, label: "traced" },
  ], { equal: true, x: names[u], y: names[v], fmtX: (x) => fmt(x, 2), fmtY: (y) => fmt(y, 2), empty: "no points traced" });
  const errors = truth.length > 1 ? traced.map((p, i) => [i, 1000 * distanceToPolyline(p, truth)]) : [];
  plot($("edge-error"), [
    { points: errors, cls: "error-mm", colour: "#b3261e", width: 1.5, label: "distance to true edge" },
  ], { equal: false, x: "traced point", y: "mm", fmtX: (v) => fmt(v, 0), fmtY: (v) => fmt(v, 2), empty: "no ground truth to compare with" });
}

// ---- the camera ----

let cameraCell = null;
let snapshotUrl = null;

function setCameraCell(cell) {
  if (cell && cell !== cameraCell) {
    cameraCell = cell;
    $("camera-cell").textContent = cell;
  }
}

async function refreshSnapshot() {
  if (!cameraCell) setCameraCell(state.cells.length ? state.cells[0].id : null);
  if (cameraCell) {
    try {
      const response = await fetch(`/v1/cells/${encodeURIComponent(cameraCell)}/snapshot.png`, { cache: "no-store", headers: readHeaders() });
      if (!response.ok) {
        const body = await response.json().catch(() => ({}));
        throw new Error(`${response.status}: ${body.error || response.statusText}`);
      }
      const pixels = response.headers.get("x-edgetrace-edge-pixels");
      const blob = await response.blob();
      if (snapshotUrl) URL.revokeObjectURL(snapshotUrl);
      snapshotUrl = URL.createObjectURL(blob);
      $("snapshot").src = snapshotUrl;
      $("camera-note").textContent = pixels === "0" ? "no edge detected in this frame" : `detected edge: ${pixels} pixels (magenta) · ${new Date().toLocaleTimeString()}`;
    } catch (e) {
      $("camera-note").textContent = `camera snapshot of ${cameraCell} failed: ${e.message}`;
    }
  }
  setTimeout(refreshSnapshot, SNAPSHOT_MS);
}

// ---- polling and the form ----

async function refresh() {
  try {
    const [cells, jobs] = await Promise.all([api("GET", "/v1/cells"), api("GET", "/v1/jobs")]);
    state.cells = cells.cells;
    state.jobs = jobs.jobs;
    $("status").textContent = `${state.cells.length} cell(s) · ${state.jobs.length} job(s) · updated ${new Date().toLocaleTimeString()}`;
    if (!state.selectedJob && state.jobs.length) {
      const running = state.jobs.find((j) => j.state === "running");
      state.selectedJob = (running || state.jobs[0]).id;
    }
    renderCells();
    renderJobs();
    renderTopView();
    const selected = state.jobs.find((j) => j.id === state.selectedJob);
    if (selected) showJob(selected);
  } catch (e) {
    showError(e.message);
  }
}

// Posts a job request with the token from the form; the new job is selected and followed, or the
// API's refusal shown in the banner.
async function submitJob(button, request) {
  clearError();
  const token = $("token").value.trim();
  if (token) sessionStorage.setItem(TOKEN_KEY, token); else sessionStorage.removeItem(TOKEN_KEY);
  button.disabled = true;
  try {
    const job = await api("POST", "/v1/jobs", { ...request, mode: $("mode").value });
    const parts = job.kind === "fleet" && job.plan ? ` in ${job.plan.parts.length} part(s)` : "";
    $("start-result").textContent = `${job.kind === "fleet" ? "fleet job" : "job"} ${job.id.slice(0, 8)} queued on ${job.cell}${parts}`;
    state.selectedJob = job.id;
    state.jobs.unshift(job);
    renderJobs();
    showJob(job);
    if (job.kind === "fleet") refresh(); // lists its parts
  } catch (e) {
    $("start-result").textContent = "";
    showError(e.message);
  } finally {
    button.disabled = false;
  }
}

function startJob(event) {
  event.preventDefault();
  const cell = $("cell").value;
  if (!cell) { clearError(); showError("no cell to start a job on: none is on the bus"); return; }
  submitJob($("submit"), { cell });
}

// A corner of the region as typed: numbers where they parse, otherwise the text itself, so the
// API's check names what is wrong.
function regionPoint(fieldset) {
  return ["x", "y", "z"].map((axis) => {
    const text = fieldset.querySelector(`input[name=${axis}]`).value.trim();
    const number = Number(text);
    return text !== "" && isFinite(number) ? number : text;
  });
}

// A region job: the region's corners, and "any" or the cells chosen.
function startFleetJob(event) {
  event.preventDefault();
  const chosen = Array.from($("region-cells").selectedOptions).map((o) => o.value);
  const cells = chosen.length === 0 || chosen.includes(ANY_CELL) ? { cell: ANY_CELL } : { cells: chosen };
  const region = { start: regionPoint($("region-start")), end: regionPoint($("region-end")) };
  submitJob($("submit-fleet"), { ...cells, region });
}

$("token").value = sessionStorage.getItem(TOKEN_KEY) || "";
$("metrics-link").href = withReadToken("/metrics");
$("start").addEventListener("submit", startJob);
$("start-fleet").addEventListener("submit", startFleetJob);
$("cell").addEventListener("change", () => setCameraCell($("cell").value));
refresh().then(refreshSnapshot);
setInterval(refresh, POLL_MS);
