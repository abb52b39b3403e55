// The panel's experiments section (docs/panel.md, "Experiments"): start an experiment of the plan in the
// editor (web/plans.js) over several controllers and trials (POST /api/experiments), the stored
// experiments (GET /api/experiments), and for the chosen one each controller's trials overlaid, aligned
// on a plan step (GET /api/compare?align=step&step=N), with the mean ± sd band of each controller
// computed here from the same series, and the per-controller statistics of the server. Plain script, no
// build: window.softpneuExperiments.
(function () {
  "use strict";
  const $ = (id) => document.getElementById(id);
  const API = window.softpneuApi;  // web/api.js
  const COLORS = ["#1565c0", "#c62828", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f"];
  // fill of a controller's mean ± sd band: its colour, translucent
  const FILLS = ["rgba(21,101,192,.18)", "rgba(198,40,40,.18)", "rgba(46,125,50,.18)", "rgba(239,108,0,.18)",
    "rgba(106,27,154,.18)", "rgba(0,131,143,.18)"];
  const MAX_COMPARE = 20;  // GET /api/compare takes up to 20 runs

  const state = { experiments: [], selected: null, detail: null, overlay: null, started: [], error: null };
  window.softpneuExperiments = state;
  let plot = null;
  // the run statuses of GET /api/meta (in their order): the one that is not final runs; the first final
  // one is a trial that ran to its end (the only ones the server's statistics count)
  let RUNNING = null, COMPLETED = null;

  function cell(tr, text, tag, cls) {
    const td = document.createElement(tag || "td");
    td.textContent = text;
    if (cls) td.className = cls;
    tr.appendChild(td);
    return td;
  }
  function num(x) {
    if (x === null || x === undefined) return "–";
    if (x === "inf") return "∞";
    return typeof x === "number" ? (Math.abs(x) >= 100 || (Math.abs(x) < 1e-3 && x !== 0) ? x.toExponential(2) : x.toFixed(3)) : String(x);
  }
  function armName(c) { return c.controller || c.name; }

  // -- list ------------------------------------------------------------------------------------------
  let listSeq = 0;
  async function refresh() {
    const seq = ++listSeq;
    const r = await API.request("GET", "/api/experiments?limit=50");
    if (seq !== listSeq) return;
    if (!r.ok) { $("experiments-message").textContent = "cannot list: " + API.message(r.data, "HTTP " + r.status); return; }
    state.experiments = r.data.experiments || [];
    $("experiments-message").textContent = `${r.data.total} experiment${r.data.total === 1 ? "" : "s"}`;
    const tb = $("experiments").querySelector("tbody");
    tb.replaceChildren();
    for (const e of state.experiments) {
      const tr = document.createElement("tr");
      tr.dataset.id = e.id;
      if (e.id === state.selected) tr.classList.add("selected");
      const ctrls = (e.controllers || []).map(armName).join(", ");
      const runs = e.runs_stored !== undefined ? e.runs_stored : e.runs;
      const total = e.trials * (e.controllers || []).length;
      cell(tr, e.id); cell(tr, e.name || ""); cell(tr, e.status, "td", "status-" + e.status);
      cell(tr, `${e.trials} × ${(e.controllers || []).length}` + (typeof runs === "number" ? ` (${runs}/${total} runs)` : ""));
      cell(tr, ctrls); cell(tr, e.rig || ""); cell(tr, (e.created || "").slice(0, 19).replace("T", " "));
      const act = document.createElement("td");
      const b = document.createElement("button");
      b.type = "button"; b.className = "show"; b.textContent = "show";
      b.title = "each controller's trials overlaid, mean ± sd";
      b.addEventListener("click", () => window.softpneuRouter.go("#/experiments/" + e.id));
      act.appendChild(b);
      if (e.status === RUNNING) {
        const s = document.createElement("button");
        s.type = "button"; s.className = "stop"; s.textContent = "stop"; s.title = "POST /api/experiments/{id}/stop";
        s.addEventListener("click", async () => { await API.request("POST", `/api/experiments/${e.id}/stop`); refresh(); });
        act.appendChild(s);
      }
      tr.appendChild(act);
      tb.appendChild(tr);
    }
    state.listed = (state.listed || 0) + 1;
  }

  // -- start -----------------------------------------------------------------------------------------
  async function start(ev) {
    ev.preventDefault();
    $("err-exp").textContent = "";
    const editor = window.softpneuPlan;
    editor.clearErrors();
    const { plan, bad } = editor.read();
    for (const [loc, msg] of bad) editor.showError(loc, msg);
    const names = $("exp-controllers").value.split(",").map((x) => x.trim()).filter((x) => x);
    const trials = Number($("exp-trials").value);
    const problems = [];
    if (!names.length) problems.push("controllers: name at least one");
    if (!Number.isInteger(trials) || trials < 1) problems.push("trials: must be a whole number >= 1");
    const seedText = $("exp-seed").value.trim();
    const seed = seedText === "" ? null : Number(seedText);
    if (seed !== null && (!Number.isInteger(seed) || seed < 0)) problems.push("seed: must be a whole number >= 0");
    if (bad.length) problems.push("the plan: see its rows");
    if (problems.length) { $("err-exp").textContent = problems.join("; "); return; }
    // the panel's controller takes the panel's gains; the others run with their defaults
    const panel = window.softpneu;
    const here = $("controller").value;
    const gains = {};
    document.querySelectorAll("#gain-fields input[data-gain]").forEach((i) => { gains[i.dataset.gain] = Number(i.value); });
    const body = {
      plan, trials, order: $("exp-order").value, rig: $("rig").value || "sim", plant: $("plant").value,
      controllers: names.map((n) => ({ name: n, gains: n === here ? gains : {} })),
      name: $("exp-name").value.trim(),
    };
    if (seed !== null) body.seed = seed;
    $("exp-start").disabled = true;
    const r = await API.request("POST", "/api/experiments", body);
    $("exp-start").disabled = false;
    if (!r.ok) {
      state.error = r.data;
      const detail = r.data && Array.isArray(r.data.detail) ? r.data.detail : [];
      const msgs = [];
      for (const d of detail) {
        const loc = (d.loc || []).slice(d.loc && d.loc[0] === "body" ? 1 : 0);
        if (loc[0] === "plan") editor.showError(loc.slice(1), d.msg);  // at its row of the editor
        else msgs.push(`${loc.join(".")}: ${d.msg}`);
      }
      $("err-exp").textContent = msgs.join("; ") || (detail.length ? "the plan: see its rows" : `HTTP ${r.status}`);
      return;
    }
    state.started.push(r.data.id);
    if (panel && panel.meta) { /* the page is ready: nothing more to set up */ }
    window.softpneuRouter.go("#/experiments/" + r.data.id);
  }

  // -- one experiment: overlay and statistics --------------------------------------------------------
  let pollTimer = null, showSeq = 0;
  async function select(id) {
    clearTimeout(pollTimer);
    state.selected = id;
    document.querySelectorAll("#experiments tbody tr").forEach((tr) => tr.classList.toggle("selected", Number(tr.dataset.id) === id));
    await show();
  }
  async function show() {
    const id = state.selected;
    if (id == null) return;
    const seq = ++showSeq;
    const r = await API.request("GET", `/api/experiments/${id}`);
    if (seq !== showSeq) return;
    if (!r.ok) { $("err-exp-view").textContent = API.message(r.data, "HTTP " + r.status); return; }
    const e = state.detail = r.data;
    $("experiment-view").hidden = false;
    const live = e.live ? ` · trial ${e.live.trials_done + 1} of ${e.live.trials_total} running` : "";
    $("exp-title").textContent = `experiment ${e.id}${e.name ? " (" + e.name + ")" : ""} · ${e.status}${live}`;
    progress(e);
    renderStats(e);
    await overlay(e, seq);
    strip(e);
    if (e.status === RUNNING) pollTimer = setTimeout(() => { if (state.selected === id) { refresh(); show(); } }, 1000);
    else refresh();
  }
  function armKey(run) { return run.controller + " " + JSON.stringify(run.gains || {}); }
  // a rest between trials (no trial number; tagged rest): shown as a rest, never as a controller's trial
  function isRest(run) { return run.rest === true || run.trial === null || run.trial === undefined || (run.tags || []).includes("rest"); }
  // trial k of N, the rests done, the current trial's run (watched on Live by the link)
  function progress(e) {
    const box = $("exp-progress");
    const trials = (e.runs || []).filter((x) => !isRest(x));
    const rests = (e.runs || []).filter(isRest);
    const total = e.live ? e.live.trials_total : e.trials * (e.controllers || []).length;
    const done = e.live ? e.live.trials_done : trials.filter((x) => x.status !== RUNNING).length;
    box.hidden = false;
    $("exp-progress-bar").max = Math.max(1, total);
    $("exp-progress-bar").value = done;
    const cur = e.live && e.live.current_run;
    const curRun = (e.runs || []).find((x) => x.id === cur);
    const what = !e.live ? `${done} of ${total} trials done`
      : curRun && isRest(curRun) ? `resting before trial ${done + 1} of ${total} (run ${cur})`
      : `trial ${Math.min(done + 1, total)} of ${total} running` + (cur ? ` (run ${cur})` : "");
    $("exp-progress-text").textContent = what + (rests.length ? ` · ${rests.length} rest${rests.length === 1 ? "" : "s"}: ` +
      rests.map((x) => `run ${x.id} ${x.status}`).join(", ") : "");
    const link = $("exp-live-run");
    link.hidden = !(e.live && cur);
    link.onclick = (ev) => {
      ev.preventDefault();
      if (window.softpneu.watchSession && cur) window.softpneu.watchSession(cur, e.plant || "planar");
      window.softpneuRouter.go("#/live");
    };
    state.progress = { done, total, current: cur || null, rests: rests.map((x) => ({ id: x.id, status: x.status })),
      trials: trials.length };
  }

  // -- a box and strip plot per metric: every completed trial's value, by controller (SVG) ----------------
  function quantile(sorted, q) {
    if (!sorted.length) return null;
    const pos = (sorted.length - 1) * q, lo = Math.floor(pos), hi = Math.ceil(pos);
    return sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo);
  }
  function strip(e) {
    const runs = (e.runs || []).filter((x) => !isRest(x) && x.status === COMPLETED);
    const names = [];
    for (const r of runs) for (const [k, v] of Object.entries(r.metrics || {})) if (typeof v === "number" && !names.includes(k)) names.push(k);
    const sel = $("exp-metric");
    const prev = sel.value || "theta_iae";
    sel.replaceChildren(...names.map((n) => new Option(n, n)));
    if (names.includes(prev)) sel.value = prev;
    const metric = sel.value;
    const box = $("exp-strip");
    box.replaceChildren();
    if (!metric) { state.strip = null; return; }
    const arms = [];
    for (const r of runs) if (!arms.includes(armKey(r))) arms.push(armKey(r));
    const groups = arms.map((a) => runs.filter((r) => armKey(r) === a).map((r) => ({ run: r.id, v: r.metrics[metric] }))
      .filter((x) => typeof x.v === "number" && Number.isFinite(x.v)));
    const all = groups.flat().map((x) => x.v);
    const W = Math.max(240, (box.clientWidth || 320)), H = 200, L = 54, B = 24;
    const NS = "http://www.w3.org/2000/svg";
    const svg = document.createElementNS(NS, "svg");
    svg.setAttribute("width", W); svg.setAttribute("height", H); svg.setAttribute("role", "img");
    svg.setAttribute("aria-label", `${metric} per controller`);
    const el = (tag, attrs, text) => {
      const n = document.createElementNS(NS, tag);
      for (const [k, v] of Object.entries(attrs)) n.setAttribute(k, v);
      if (text !== undefined) n.textContent = text;
      svg.appendChild(n);
      return n;
    };
    const fg = window.softpneuRouter.theme().fg;
    if (!all.length) { el("text", { x: L, y: H / 2, fill: fg, "font-size": 12 }, "no finite value"); box.appendChild(svg); return; }
    let lo = Math.min(...all), hi = Math.max(...all);
    if (hi === lo) { hi += Math.abs(hi) * 0.1 + 1e-9; lo -= Math.abs(lo) * 0.1 + 1e-9; }
    const pad = (hi - lo) * 0.08;
    lo -= pad; hi += pad;
    const y = (v) => 8 + (H - B - 8) * (1 - (v - lo) / (hi - lo));
    const bw = (W - L - 10) / Math.max(1, arms.length);
    el("line", { x1: L, y1: 8, x2: L, y2: H - B, stroke: fg, "stroke-width": 1 });
    for (const v of [lo + pad, (lo + hi) / 2, hi - pad]) {
      el("text", { x: L - 4, y: y(v) + 4, fill: fg, "font-size": 10, "text-anchor": "end" }, num(v));
    }
    const stats = [];
    groups.forEach((g, a) => {
      const cx = L + bw * (a + 0.5);
      const colour = COLORS[a % COLORS.length];
      const vs = g.map((x) => x.v).sort((p, q) => p - q);
      const q1 = quantile(vs, 0.25), med = quantile(vs, 0.5), q3 = quantile(vs, 0.75);
      if (vs.length) {
        el("rect", { x: cx - bw * 0.2, y: y(q3), width: bw * 0.4, height: Math.max(1, y(q1) - y(q3)), fill: FILLS[a % FILLS.length],
          stroke: colour, class: "box" });
        el("line", { x1: cx - bw * 0.2, x2: cx + bw * 0.2, y1: y(med), y2: y(med), stroke: colour, "stroke-width": 2 });
      }
      g.forEach((x, i) => {
        const jitter = g.length > 1 ? (i / (g.length - 1) - 0.5) * bw * 0.3 : 0;
        const c = el("circle", { cx: cx + jitter, cy: y(x.v), r: 3.5, fill: colour, class: "trial" });
        c.dataset.run = x.run;
        const tip = document.createElementNS(NS, "title");
        tip.textContent = `run ${x.run}: ${num(x.v)}`;
        c.appendChild(tip);
      });
      el("text", { x: cx, y: H - 8, fill: fg, "font-size": 11, "text-anchor": "middle" }, arms[a].split(" ")[0]);
      stats.push({ controller: arms[a].split(" ")[0], n: vs.length, median: med, q1, q3 });
    });
    box.appendChild(svg);
    state.strip = { metric, stats, points: groups.reduce((n, g) => n + g.length, 0) };
  }
  function armLabel(pc) { return pc.controller; }
  function armTitle(pc) { return pc.gains && Object.keys(pc.gains).length ? JSON.stringify(pc.gains) : "default gains"; }
  function perControllerCount(trials, name) { return trials.filter((t) => t.controller === name).length; }

  function renderStats(e) {
    const t = $("exp-stats");
    const head = t.querySelector("thead"), body = t.querySelector("tbody");
    head.replaceChildren(); body.replaceChildren();
    const hr = document.createElement("tr");
    for (const h of ["controller", "trials", "trials completed", "metric", "mean ± sd", "min", "max", "n"]) cell(hr, h, "th");
    head.appendChild(hr);
    const channel = $("exp-channel").value;
    for (const pc of (e.per_controller || []).filter((x) => !x.rest)) {
      const metrics = pc.metrics || {};
      // the run's own metrics of the plotted channel, then its per-step ones
      const names = Object.keys(metrics).filter((m) => m.startsWith(channel + "_") || m.includes("]." + channel + "_"));
      if (!names.length) {
        const tr = document.createElement("tr");
        tr.dataset.controller = pc.controller;
        cell(tr, armLabel(pc)); cell(tr, pc.trials); cell(tr, pc.completed); cell(tr, "(no completed trial yet)", "td", "muted");
        body.appendChild(tr);
      }
      for (const m of names) {
        const s = metrics[m];
        const tr = document.createElement("tr");
        tr.dataset.controller = pc.controller; tr.dataset.metric = m;
        cell(tr, armLabel(pc)).title = armTitle(pc); cell(tr, pc.trials); cell(tr, pc.completed); cell(tr, m);
        cell(tr, `${num(s.mean)} ± ${num(s.sd)}`, "td", "num"); cell(tr, num(s.min), "td", "num");
        cell(tr, num(s.max), "td", "num"); cell(tr, String(s.n) + (s.nonfinite ? ` (+${s.nonfinite} ∞)` : ""), "td", "num");
        body.appendChild(tr);
      }
    }
  }

  // mean and sample sd over the runs that have a value at each point (null where none does; sd null below two)
  function meanSd(columns, n) {
    const mean = new Array(n).fill(null), sd = new Array(n).fill(null);
    for (let i = 0; i < n; i++) {
      const v = columns.map((c) => c[i]).filter((x) => x !== null && x !== undefined && Number.isFinite(x));
      if (!v.length) continue;
      const m = v.reduce((a, b) => a + b, 0) / v.length;
      mean[i] = m;
      if (v.length >= 2) sd[i] = Math.sqrt(v.reduce((a, b) => a + (b - m) * (b - m), 0) / (v.length - 1));
    }
    return { mean, sd };
  }

  async function overlay(e, seq) {
    const done = (e.runs || []).filter((x) => x.status === COMPLETED && !isRest(x));
    $("err-exp-view").textContent = "";
    if (!done.length) { state.overlay = null; if (plot) { plot.destroy(); plot = null; } $("plot-experiment").replaceChildren(); return; }
    const runs = done.slice(0, MAX_COMPARE);
    if (done.length > MAX_COMPARE) $("err-exp-view").textContent = `the first ${MAX_COMPARE} completed trials are plotted`;
    const channel = $("exp-channel").value;
    const step = Math.max(0, Math.round(Number($("exp-step").value) || 0));
    const r = await API.request("GET", `/api/compare?runs=${runs.map((x) => x.id).join(",")}&channels=${channel}&align=step&step=${step}`);
    if (seq !== showSeq) return;
    if (!r.ok) {
      // the server's message (a run without that step: 422 at ["query", "step"])
      $("err-exp-view").textContent = "cannot align: " + API.message(r.data, "HTTP " + r.status);
      state.overlay = { error: r.data };
      return;
    }
    const data = r.data;
    const arms = [];
    for (const run of runs) if (!arms.includes(armKey(run))) arms.push(armKey(run));
    const series = [{ label: "t" }], columns = [data.t], bands = [], labels = [], trials = [];
    runs.forEach((run) => {
      const a = arms.indexOf(armKey(run));
      series.push({ label: `${run.controller} trial ${run.trial} (run ${run.id})`, stroke: COLORS[a % COLORS.length], width: 1, alpha: 0.6 });
      columns.push(data.series[String(run.id)][channel]);
      trials.push({ run: run.id, trial: run.trial, controller: run.controller, arm: a });
    });
    const stats = [];
    arms.forEach((key, a) => {
      const cols = runs.filter((run) => armKey(run) === key).map((run) => data.series[String(run.id)][channel]);
      const { mean, sd } = meanSd(cols, data.t.length);
      const hi = mean.map((m, i) => (m === null || sd[i] === null ? null : m + sd[i]));
      const lo = mean.map((m, i) => (m === null || sd[i] === null ? null : m - sd[i]));
      const name = key.split(" ")[0];
      const colour = COLORS[a % COLORS.length];
      const base = columns.length;
      series.push({ label: `${name} mean`, stroke: colour, width: 2.5 });
      series.push({ label: `${name} mean + sd`, stroke: colour, width: 0.5, dash: [4, 4] });
      series.push({ label: `${name} mean − sd`, stroke: colour, width: 0.5, dash: [4, 4] });
      columns.push(mean, hi, lo);
      bands.push({ series: [base + 1, base + 2], fill: FILLS[a % FILLS.length] });
      labels.push(name);
      stats.push({ arm: key, controller: name, runs: cols.length, mean, sd });
    });
    const box = $("plot-experiment");
    if (plot) plot.destroy();
    box.replaceChildren();
    const xlabel = `t since step ${step} (s)`;
    plot = new uPlot({
      title: `${channel} of each trial, mean ± sd per controller`, width: Math.max(400, (box.clientWidth || 900) - 10), height: 260,
      scales: { x: { time: false } }, axes: window.softpneuRouter.axes(xlabel), series, bands, legend: { show: false },
    }, columns, box);
    const perController = {};
    for (const tr of trials) perController[tr.controller] = (perController[tr.controller] || 0) + 1;
    // a compact key in place of uPlot's legend (one entry per series would be 3 per controller + 1 per trial)
    const key = $("exp-key");
    key.replaceChildren();
    labels.forEach((name, a) => {
      const sw = document.createElement("span");
      sw.className = "swatch"; sw.style.background = COLORS[a % COLORS.length];
      const t = document.createElement("span");
      t.textContent = `${name}: ${perControllerCount(trials, name)} trials`;
      key.append(sw, t);
    });
    const note = document.createElement("span");
    note.className = "muted";
    note.textContent = "thin: each trial · thick: the mean · band: mean ± sd (sample sd, point by point)";
    key.append(note);
    state.overlay = { runs: runs.map((x) => x.id), channel, step, xlabel, trials, controllers: labels, stats, perController,
      series: series.slice(1).map((x) => x.label), bands: bands.length, points: data.t.length, offsets: data.runs.map((x) => x.t0) };
  }

  async function init() {
    try {
      const meta = await API.meta();
      RUNNING = meta.statuses.find((x) => !meta.final_statuses.includes(x));
      COMPLETED = meta.final_statuses[0];
    } catch (e) {
      $("experiments-message").textContent = e.message;
      return;
    }
    $("exp-form").addEventListener("submit", start);
    $("refresh-experiments").addEventListener("click", refresh);
    $("exp-step").addEventListener("change", show);
    $("exp-channel").addEventListener("change", show);
    $("exp-metric").addEventListener("change", () => { if (state.detail) strip(state.detail); });
    window.softpneuRouter.on("experiments", (route) => {
      refresh();
      if (route.id !== null && route.id !== state.selected) select(route.id);
      else if (route.id === null) { clearTimeout(pollTimer); state.selected = null; $("experiment-view").hidden = true; }
    });
    if (window.softpneuRouter.page === "experiments") {
      const route = window.softpneuRouter.route;
      if (route.id !== null) select(route.id);
    }
    refresh();
  }
  Object.assign(state, { refresh, select, show, meanSd });
  if (document.readyState === "loading") document.addEventListener("DOMContentLoaded", init);
  else init();
})();
