/* softpneu control panel: plain JS, no build step. State for tests and debugging: window.softpneu. */
"use strict";
(function () {
  const WINDOW_S = 10;        // rolling plot window (s of session time)
  const STREAM_RATE = 30;     // Hz asked of the websocket stream
  const token = new URLSearchParams(location.search).get("token");

  const S = window.softpneu = {
    catalogue: null,    // GET /api/controllers
    session: null,      // id of the session this page started (or watches)
    channels: [],       // stream header's channel names
    header: null,       // stream header message
    latest: null,       // newest sample {channel: value}
    frames: 0,          // binary frames received
    end: null,          // the stream's final message
    status: "idle",
    runs: [],           // last GET /api/runs answer's runs
    buffers: {},        // channel -> rolling array
    stability: null,    // last POST /api/check answer shown in the badge ({holds, conditions, local, ...} or {error})
    checks: 0,          // stability checks answered (and shown)
    setpoints: [],      // PATCH answers of setpoint changes made from the page
    selected: new Set(),// run ids ticked for comparison
    compare: null,      // {runs, data (GET /api/compare answer), series (uPlot series labels)}
  };
  const $ = (id) => document.getElementById(id);

  // -- API ------------------------------------------------------------------------------------------
  async function api(method, path, body) {
    const headers = {};
    if (body !== undefined) headers["Content-Type"] = "application/json";
    if (token) headers["X-Softpneu-Token"] = token;
    const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    let data = null;
    try { data = await r.json(); } catch (e) { data = null; }
    return { ok: r.ok, status: r.status, data };
  }

  // -- field errors ---------------------------------------------------------------------------------
  function clearErrors() {
    document.querySelectorAll(".err").forEach((e) => { e.textContent = ""; });
    document.querySelectorAll(".field.invalid").forEach((e) => e.classList.remove("invalid"));
  }
  function showError(field, msg) {
    const span = $("err-" + field);
    if (span) {
      span.textContent = msg;
      const f = span.closest(".field");
      if (f) f.classList.add("invalid");
    } else {
      $("err-form").textContent = (field ? field + ": " : "") + msg;
    }
  }
  // {"detail":[{"loc":["body","gains","kp"],"msg":...}]} -> messages next to the fields
  function showDetail(data, status) {
    const detail = data && Array.isArray(data.detail) ? data.detail : null;
    if (!detail) { showError("", `HTTP ${status}`); return; }
    for (const d of detail) {
      const loc = (d.loc || []).slice(d.loc && d.loc[0] === "body" ? 1 : 0);
      showError(loc.join("."), d.msg);
    }
  }

  // -- form -----------------------------------------------------------------------------------------
  function fmt(x) { return x === "inf" ? "∞" : x === "-inf" ? "-∞" : String(x); }
  function specFor(plant, name) {
    return S.catalogue.controllers.find((c) => c.plant === plant && c.name === name);
  }
  function fillPlants() {
    const sel = $("plant");
    sel.innerHTML = "";
    for (const p of S.catalogue.plants) sel.add(new Option(p, p));
  }
  function fillControllers() {
    const plant = $("plant").value;
    const sel = $("controller");
    const prev = sel.value;
    sel.innerHTML = "";
    for (const c of S.catalogue.controllers.filter((c) => c.plant === plant)) {
      sel.add(new Option(`${c.name} ${c.equation || ""}`.trim(), c.name));
    }
    if ([...sel.options].some((o) => o.value === prev)) sel.value = prev;
    document.body.classList.toggle("spatial", plant === "spatial");
    fillGains();
  }
  function fillGains() {
    const spec = specFor($("plant").value, $("controller").value);
    const box = $("gain-fields");
    box.innerHTML = "";
    $("controller-desc").textContent = spec ? `${spec.description} (command: ${spec.command})` : "";
    if (!spec) return;
    for (const g of spec.gains) {
      const div = document.createElement("div");
      div.className = "field";
      div.dataset.field = "gains." + g.name;
      const lo = g.exclusive_min ? "(" : "[";
      div.innerHTML =
        `<label for="gain-${g.name}"></label><input id="gain-${g.name}" type="number" step="any">` +
        `<span class="hint"></span><span class="err" id="err-gains.${g.name}"></span>`;
      div.querySelector("label").textContent = g.name;
      const inp = div.querySelector("input");
      inp.value = g.default;
      inp.dataset.gain = g.name;
      if (typeof g.min === "number") inp.min = g.min;
      if (typeof g.max === "number") inp.max = g.max;
      inp.title = g.description || "";
      div.querySelector(".hint").textContent =
        `${g.description || ""} — ${lo}${fmt(g.min)}, ${fmt(g.max)}], default ${fmt(g.default)}`;
      box.appendChild(div);
    }
  }
  function num(id) {
    const v = $(id).value.trim();
    return v === "" ? NaN : Number(v);
  }
  // The request body and the client-side violations ({field: message}); nothing is sent half-valid.
  function readForm() {
    const plant = $("plant").value, controller = $("controller").value;
    const spec = specFor(plant, controller);
    const bad = {};
    const gains = {};
    for (const g of spec ? spec.gains : []) {
      const raw = $("gain-" + g.name).value.trim();
      const v = raw === "" ? NaN : Number(raw);
      const lo = g.exclusive_min ? "(" : "[";
      const min = typeof g.min === "number" ? g.min : -Infinity;
      const max = typeof g.max === "number" ? g.max : Infinity;
      if (!Number.isFinite(v)) bad["gains." + g.name] = `${raw || "empty"} is not a finite number`;
      else if (v < min || (g.exclusive_min && v === min) || v > max)
        bad["gains." + g.name] = `${raw} is outside ${lo}${fmt(g.min)}, ${fmt(g.max)}]`;
      gains[g.name] = v;
    }
    const setpoint = { theta: num("theta") };
    if (!Number.isFinite(setpoint.theta)) bad["setpoint.theta"] = "must be a finite number";
    if (plant === "spatial") {
      setpoint.gamma = num("gamma");
      if (!Number.isFinite(setpoint.gamma)) bad["setpoint.gamma"] = "must be a finite number";
    }
    const duration = num("duration");
    if (!(duration > 0) || !Number.isFinite(duration)) bad["duration"] = "must be a number > 0";
    const f0 = num("f0");
    if (!Number.isFinite(f0)) bad["disturbances.f0"] = "must be a finite number";
    const body = { plant, controller, gains, setpoint, duration, realtime: true, disturbances: { f0 } };
    return { body, bad };
  }

  async function start(ev) {
    ev.preventDefault();
    clearErrors();
    const { body, bad } = readForm();
    if (Object.keys(bad).length) {
      // Nothing is started. Ask the server's check (which changes nothing) for its own message.
      const chk = await api("POST", "/api/check", {
        plant: body.plant, controller: body.controller,
        gains: Object.fromEntries(Object.entries(body.gains).filter(([, v]) => Number.isFinite(v))),
      });
      const server = {};
      if (chk.status === 422 && chk.data && Array.isArray(chk.data.detail)) {
        for (const d of chk.data.detail) server[(d.loc || []).slice(1).join(".")] = d.msg;
      }
      for (const [field, msg] of Object.entries(bad)) showError(field, server[field] || msg);
      S.status = "invalid";
      return;
    }
    $("start").disabled = true;
    const r = await api("POST", "/api/sessions", body);
    if (!r.ok) {
      showDetail(r.data, r.status);
      $("start").disabled = false;
      S.status = "invalid";
      return;
    }
    watch(r.data.id, body.plant);
  }

  // -- live stability badge (POST /api/check, debounced; only valid input is sent) --------------------
  let checkTimer = null, checkSeq = 0;
  function scheduleCheck() {
    clearTimeout(checkTimer);
    checkTimer = setTimeout(runCheck, 250);
  }
  function badge(cls, text, title) {
    const el = $("stability");
    el.className = "badge " + cls;
    el.textContent = text;
    if (title !== undefined) el.title = title;
  }
  function short(x) { return typeof x === "number" ? (Math.abs(x) >= 100 || (Math.abs(x) < 1e-2 && x !== 0) ? x.toExponential(2) : x.toFixed(3)) : String(x); }
  async function runCheck() {
    if (!S.catalogue) return;
    const { body, bad } = readForm();
    const seq = ++checkSeq;
    const relevant = Object.keys(bad).filter((k) => k !== "duration");
    if (relevant.length) {
      S.stability = { invalid: relevant };
      badge("badge-none", "stability: – (fix " + relevant.join(", ") + ")");
      return;
    }
    $("stability").classList.add("badge-busy");
    const r = await api("POST", "/api/check", {
      plant: body.plant, controller: body.controller, gains: body.gains, setpoint: body.setpoint,
      disturbances: body.disturbances, local: true,
    });
    if (seq !== checkSeq) return; // a newer check is under way
    if (!r.ok) {
      const d = r.data && Array.isArray(r.data.detail) ? r.data.detail[0] : null;
      const where = d ? (d.loc || []).slice(1).join(".") : "";
      S.stability = { error: r.status, detail: r.data };
      badge("badge-fail", "stability: cannot check" + (d ? ` (${where}: ${d.msg})` : ` (HTTP ${r.status})`));
    } else {
      const rep = r.data;
      S.stability = rep;
      const loc = rep.local ? (rep.local.stable ? " · locally stable" : " · locally unstable") : "";
      const conds = rep.conditions || [];
      const detail = conds.map((c) => `${c.equation} ${c.name}: margin ${short(c.margin)} ${c.holds ? "✓" : "✗"}`).join("\n");
      if (rep.holds) {
        let text = "stable: conditions hold";
        if (conds.length) {
          const min = conds.reduce((a, c) => (c.margin < a.margin ? c : a));
          text += `, smallest margin ${short(min.margin)} ${min.equation}`;
        } else {
          text += " (the paper states none for this controller)";
        }
        badge("badge-ok", text + loc, detail || (rep.notes || []).join("; "));
      } else {
        const first = conds.find((c) => !c.holds);
        const text = first ? `fails ${first.equation}: ${first.name} (margin ${short(first.margin)})` : "conditions do not hold";
        badge("badge-fail", text + loc, detail);
      }
    }
    S.checks++;
  }

  // -- live stream ----------------------------------------------------------------------------------
  let ws = null;
  function watch(id, plant) {
    if (ws) { try { ws.close(); } catch (e) { /* already closed */ } }
    S.session = id; S.channels = []; S.header = null; S.latest = null; S.frames = 0; S.end = null;
    S.buffers = {}; S.plant = plant;
    S.status = "starting";
    $("session-id").textContent = id;
    setStatus("starting");
    $("stop").disabled = false;
    setButtons(true);
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    let url = `${proto}//${location.host}/api/sessions/${id}/stream?rate=${STREAM_RATE}`;
    if (token) url += "&token=" + encodeURIComponent(token);
    ws = new WebSocket(url);
    ws.binaryType = "arraybuffer";
    ws.onmessage = (m) => {
      if (typeof m.data === "string") {
        const msg = JSON.parse(m.data);
        if (msg.type === "channels") {
          S.header = msg; S.channels = msg.channels;
          for (const c of msg.channels) S.buffers[c] = [];
          buildPlots();
          setStatus(msg.status);
        } else if (msg.type === "end") {
          ended(msg);
        } else if (msg.type === "error") {
          showDetail(msg, "stream");
          ended({ status: "error", error: JSON.stringify(msg.detail) });
        }
        return;
      }
      const dv = new DataView(m.data);
      const n = dv.byteLength / 4;
      const row = {};
      for (let i = 0; i < n && i < S.channels.length; i++) {
        const v = dv.getFloat32(i * 4, true);
        row[S.channels[i]] = v;
        S.buffers[S.channels[i]].push(v);
      }
      const tb = S.buffers.t;
      let drop = 0;
      while (drop < tb.length && tb[drop] < row.t - WINDOW_S) drop++;
      if (drop) for (const c of S.channels) S.buffers[c].splice(0, drop);
      S.latest = row; S.frames++;
      if (S.status === "starting") setStatus("running");
      schedule();
    };
    ws.onclose = () => { if (!S.end && S.session === id) ended({ status: "disconnected" }); };
  }
  function setStatus(s) {
    S.status = s;
    const el = $("session-status");
    el.textContent = s;
    el.className = "status-" + s;
  }
  function ended(msg) {
    S.end = msg;
    setStatus(msg.status);
    if (msg.error) $("err-form").textContent = msg.error;
    $("stop").disabled = true;
    $("start").disabled = false;
    setButtons(false);
    schedule();
    loadRuns();
  }
  function setButtons(on) { $("set-theta").disabled = !on; $("set-gamma").disabled = !on; }
  // Change the running session's setpoint (PATCH /api/sessions/{id}); applied at the next tick.
  async function setSetpoint() {
    if (S.session == null || S.end) return;
    for (const f of ["setpoint.theta", "setpoint.gamma"]) {
      $("err-" + f).textContent = "";
      $("err-" + f).closest(".field").classList.remove("invalid");
    }
    const setpoint = { theta: num("theta") };
    if (S.plant === "spatial") setpoint.gamma = num("gamma");
    let bad = false;
    for (const [k, v] of Object.entries(setpoint)) {
      if (!Number.isFinite(v)) { showError("setpoint." + k, "must be a finite number"); bad = true; }
    }
    if (bad) return;
    const r = await api("PATCH", `/api/sessions/${S.session}`, { setpoint });
    if (!r.ok) { showDetail(r.data, r.status); return; }
    S.setpoints.push(r.data);
  }
  async function stop() {
    if (S.session == null) return;
    await api("POST", `/api/sessions/${S.session}/stop`);
  }
  async function stopAll() {
    const r = await api("POST", "/api/stop");
    S.stoppedAll = r.data && r.data.stopped;
    loadRuns();
  }

  // -- plots (uPlot) --------------------------------------------------------------------------------
  const COLORS = ["#1565c0", "#c62828", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f"];
  let plots = [];
  function groups() {
    const ch = S.channels;
    const ang = ["theta", "theta_ref"].concat(S.plant === "spatial" ? ["gamma", "gamma_ref"] : []);
    return [
      { el: "plot-theta", title: "angles (rad)", series: ang.filter((c) => ch.includes(c)) },
      { el: "plot-pressure", title: "chamber pressures (bar)", series: ch.filter((c) => /^P\d+$/.test(c)) },
      { el: "plot-command", title: "commands", series: ch.filter((c) => /^u\d+$/.test(c)) },
    ];
  }
  function buildPlots() {
    for (const p of plots) p.plot.destroy();
    plots = [];
    for (const g of groups()) {
      const el = $(g.el);
      el.innerHTML = "";
      const width = Math.max(300, (el.clientWidth || 600) - 10);
      const opts = {
        title: g.title, width, height: 180,
        scales: { x: { time: false } },
        axes: [{ label: "t (s)" }, {}],
        series: [{ label: "t" }].concat(g.series.map((c, i) => ({
          label: c, stroke: COLORS[i % COLORS.length], width: 1.5, dash: /_ref$/.test(c) ? [6, 4] : undefined,
        }))),
      };
      plots.push({ group: g, plot: new uPlot(opts, [[]].concat(g.series.map(() => [])), el) });
    }
  }
  let pending = false;
  function schedule() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      for (const p of plots) p.plot.setData([S.buffers.t || []].concat(p.group.series.map((c) => S.buffers[c] || [])));
      if (S.latest) $("session-t").textContent = S.latest.t.toFixed(2);
    });
  }

  // -- run history ----------------------------------------------------------------------------------
  function metric(v) {
    if (v === null || v === undefined) return "–";
    if (v === "inf") return "∞";
    return typeof v === "number" ? (Math.abs(v) >= 100 || Math.abs(v) < 1e-3 && v !== 0 ? v.toExponential(2) : v.toFixed(3)) : String(v);
  }
  async function loadRuns() {
    const r = await api("GET", "/api/runs?limit=50");
    if (!r.ok) return;
    S.runs = r.data.runs;
    const tb = $("runs").querySelector("tbody");
    tb.innerHTML = "";
    for (const run of r.data.runs) {
      const m = run.metrics || {};
      const cells = [run.id, (run.created || "").replace("T", " ").slice(0, 19), run.controller, run.plant, run.status,
        metric(run.setpoint && run.setpoint.theta), metric(run.duration), run.samples,
        metric(m.theta_rise_time), metric(m.theta_settling_time), metric(m.theta_overshoot),
        metric(m.theta_steady_state_error), metric(m.theta_iae)];
      const tr = document.createElement("tr");
      tr.dataset.run = run.id;
      const sel = document.createElement("td");
      const cb = document.createElement("input");
      cb.type = "checkbox"; cb.className = "cmp"; cb.value = run.id; cb.checked = S.selected.has(run.id);
      cb.setAttribute("aria-label", "compare run " + run.id);
      cb.addEventListener("change", () => {
        if (cb.checked) S.selected.add(run.id); else S.selected.delete(run.id);
        updateCompareButton();
      });
      sel.appendChild(cb);
      tr.appendChild(sel);
      cells.forEach((c, i) => {
        const td = document.createElement("td");
        td.textContent = c === undefined ? "–" : c;
        if (i === 4) td.className = "status-" + run.status;
        else if (i >= 5) td.className = "num";
        tr.appendChild(td);
      });
      tb.appendChild(tr);
    }
    const known = new Set(r.data.runs.map((x) => x.id));
    for (const id of [...S.selected]) if (!known.has(id)) S.selected.delete(id);
    updateCompareButton();
    S.runsLoaded = (S.runsLoaded || 0) + 1;
  }

  // -- comparison (GET /api/compare) ----------------------------------------------------------------
  function updateCompareButton() {
    const n = S.selected.size;
    $("compare-runs").disabled = n < 2;
    $("compare-msg").textContent = n ? `${n} selected` : "";
  }
  let comparePlot = null;
  function cell(tr, text, tag, cls) {
    const td = document.createElement(tag || "td");
    td.textContent = text;
    if (cls) td.className = cls;
    tr.appendChild(td);
  }
  function fillTable(id, ids, rows) {
    const t = $(id);
    const head = t.querySelector("thead"), body = t.querySelector("tbody");
    head.innerHTML = ""; body.innerHTML = "";
    const hr = document.createElement("tr");
    cell(hr, "", "th");
    for (const rid of ids) cell(hr, "run " + rid, "th");
    head.appendChild(hr);
    for (const [name, byRun] of rows) {
      const tr = document.createElement("tr");
      tr.dataset.name = name;
      cell(tr, name, "th");
      for (const rid of ids) {
        const v = byRun[String(rid)];
        cell(tr, v !== null && typeof v === "object" ? JSON.stringify(v) : metric(v), "td", "num");
      }
      body.appendChild(tr);
    }
    if (!rows.length) {
      const tr = document.createElement("tr");
      cell(tr, "(none)", "td", "muted");
      body.appendChild(tr);
    }
  }
  async function compare() {
    const ids = [...S.selected].sort((a, b) => a - b);
    if (ids.length < 2) return;
    $("compare-msg").textContent = "comparing…";
    const r = await api("GET", `/api/compare?runs=${ids.join(",")}&channels=theta,theta_ref`);
    if (!r.ok) {
      const d = r.data && Array.isArray(r.data.detail) ? r.data.detail[0] : null;
      $("compare-msg").textContent = "cannot compare: " + (d ? d.msg : `HTTP ${r.status}`);
      return;
    }
    const data = r.data;
    const runIds = data.runs.map((x) => x.id);
    const labels = data.runs.map((x) => `run ${x.id} θ (${x.controller})`);
    $("compare").hidden = false;
    $("compare-title").textContent = `runs ${runIds.join(", ")} · align ${data.align} · dt ${data.dt} s`;
    const el = $("plot-compare");
    if (comparePlot) { comparePlot.destroy(); comparePlot = null; }
    el.innerHTML = "";
    const width = Math.max(400, (el.clientWidth || 900) - 10);
    comparePlot = new uPlot({
      title: "θ (rad) of each run", width, height: 240,
      scales: { x: { time: false } },
      axes: [{ label: "t (s)" }, {}],
      series: [{ label: "t" }].concat(labels.map((l, i) => ({ label: l, stroke: COLORS[i % COLORS.length], width: 1.5 }))),
    }, [data.t].concat(runIds.map((id) => data.series[String(id)].theta)), el);
    fillTable("compare-differ", runIds, Object.entries(data.differ || {}));
    fillTable("compare-metrics", runIds, Object.entries(data.metrics || {}));
    S.compare = { runs: runIds, data, series: labels, differ: Object.keys(data.differ || {}) };
    $("compare-msg").textContent = `${S.selected.size} selected`;
  }

  // -- start-up -------------------------------------------------------------------------------------
  async function init() {
    $("start-form").addEventListener("submit", start);
    $("stop").addEventListener("click", stop);
    $("stop-all").addEventListener("click", stopAll);
    $("refresh-runs").addEventListener("click", loadRuns);
    $("compare-runs").addEventListener("click", compare);
    $("set-theta").addEventListener("click", setSetpoint);
    $("set-gamma").addEventListener("click", setSetpoint);
    $("start-form").addEventListener("input", scheduleCheck);
    $("start-form").addEventListener("change", scheduleCheck);
    $("plant").addEventListener("change", fillControllers);
    $("controller").addEventListener("change", fillGains);
    const r = await api("GET", "/api/controllers");
    if (!r.ok) { $("conn").textContent = `cannot load the controllers (HTTP ${r.status})`; return; }
    S.catalogue = r.data;
    fillPlants();
    $("plant").value = "planar";
    fillControllers();
    $("conn").textContent = location.host;
    await loadRuns();
    scheduleCheck();
    S.ready = true;
  }
  init();
})();
