/* softpneu control panel: plain JS, no build step. State for tests and debugging: window.softpneu. */
"use strict";
(function () {
  const WINDOW_S = 10;        // rolling plot window (s of session time)
  const STREAM_RATE = 60;     // Hz asked of the websocket stream (the plots redraw once per animation frame)
  const { request: api, token, withToken } = window.softpneuApi;  // web/api.js
  let BASE = [];              // base sample channels (GET /api/meta)

  const S = window.softpneu = {
    meta: null,         // GET /api/meta: channels, statuses
    catalogue: null,    // GET /api/controllers
    session: null,      // id of the session this page started (or watches)
    channels: [],       // stream header's channel names
    header: null,       // stream header message
    latest: null,       // newest sample {channel: value}
    frames: 0,          // binary frames received
    redraws: 0,         // live plot redraws (at most one per animation frame)
    end: null,          // the stream's final message
    status: "idle",
    runs: [],           // last GET /api/runs answer's runs
    buffers: {},        // channel -> rolling array
    plots: {},          // live plot element id -> plotted channels
    stability: null,    // last POST /api/check answer shown in the badge ({holds, conditions, local, ...} or {error})
    checks: 0,          // stability checks answered (and shown)
    setpoints: [],      // PATCH answers of setpoint changes made from the page
    selected: new Set(),// run ids ticked for comparison
    compare: null,      // {runs, data (GET /api/compare answer), series (uPlot series labels), csv}
    rigs: [],           // rig kinds from GET /api/presets
    sort: { key: "id", dir: -1 },  // runs table order (client-side, over the filtered page)
    filters: {},        // runs table filters sent to GET /api/runs
    view3d: null,       // last GET/PUT /api/view3d answer
    replay: null,       // {run, t_max, answer}: the run replayed in the 3D view
    deleted: [],        // run ids deleted from the table
  };
  const $ = (id) => document.getElementById(id);

  // -- field errors ---------------------------------------------------------------------------------
  function clearErrors() {
    document.querySelectorAll("#start-form .err").forEach((e) => { e.textContent = ""; });
    document.querySelectorAll(".field.invalid").forEach((e) => e.classList.remove("invalid"));
    if (window.softpneuPlan) window.softpneuPlan.clearErrors();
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
      if (loc[0] === "plan" && window.softpneuPlan) window.softpneuPlan.showError(loc.slice(1), d.msg);  // at its row
      else showError(loc.join("."), d.msg);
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
    const tip_mass = num("tip_mass");
    if (!Number.isFinite(tip_mass) || tip_mass < 0) bad["disturbances.tip_mass"] = "must be a number >= 0";
    const rig = $("rig").value || "sim";
    const body = { rig, plant, controller, gains, setpoint, duration, realtime: true, disturbances: { f0, tip_mass } };
    return { body, bad };
  }

  async function start(ev) {
    ev.preventDefault();
    clearErrors();
    const { body, bad } = readForm();
    if ($("use-plan").checked) {
      // the plan in place of setpoint and duration (docs/api.md, "Plans"); the editor checks its numbers
      delete bad["setpoint.theta"]; delete bad["setpoint.gamma"]; delete bad.duration;
      const p = window.softpneuPlan.read();
      for (const [loc, msg] of p.bad) window.softpneuPlan.showError(loc, msg);
      if (p.bad.length && !Object.keys(bad).length) { S.status = "invalid"; return; }
      body.plan = p.plan;
      delete body.setpoint; delete body.duration;
    }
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
    S.starting = true;  // the page's own session: Live does not follow it as one started elsewhere
    if (S.followed && ws) { ws.onclose = null; ws.close(); ws = null; S.session = null; S.frames = 0; }  // stop watching it
    const r = await api("POST", "/api/sessions", body).finally(() => { S.starting = false; });
    if (!r.ok) {
      showDetail(r.data, r.status);
      $("start").disabled = false;
      S.status = "invalid";
      return;
    }
    S.planned = !!body.plan;
    S.followed = false;
    watch(r.data.id, body.plant);
    loadRuns();  // the new run is in the history from its first tick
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
  // the damping ratio the badge quotes: the least-damped oscillation's, else the smallest over the modes
  function dampingOf(local) {
    if (!local) return null;
    const z = local.least_damped ? local.least_damped.damping : local.damping;
    return typeof z === "number" && Number.isFinite(z) ? z : null;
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
      rig: body.rig, plant: body.plant, controller: body.controller, gains: body.gains, setpoint: body.setpoint,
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
      let detail = conds.map((c) => `${c.equation} ${c.name}: margin ${short(c.margin)} ${c.holds ? "✓" : "✗"}`).join("\n");
      const zeta = dampingOf(rep.local);
      if (rep.local) detail += `\nlinearised loop: ${rep.local.stable ? "stable" : "UNSTABLE"}, spectral radius ` +
        `${short(rep.local.spectral_radius)}` + (zeta !== null ? `, smallest damping ratio ζ = ${short(zeta)}` : "");
      if (rep.local && !rep.local.stable) {
        // red only for a loop that is unstable where it runs (the linearised loop at its equilibrium)
        const first = conds.find((c) => !c.holds);
        const text = "unstable: the linearised loop is unstable" + (zeta !== null ? ` (ζ = ${short(zeta)})` : "") +
          (first ? ` · fails ${first.equation}: ${first.name}` : "") + loc;
        badge("badge-fail", text, detail);
      } else if (!rep.holds && rep.local && rep.local.stable) {
        // The paper's conditions are sufficient, not necessary: failing them says nothing about this loop,
        // whose linearisation is stable (with the paper's own IDA-PBC gains, (25) fails). Amber, not red.
        const first = conds.find((c) => !c.holds);
        const text = "the paper's sufficient conditions are not met" +
          (first ? ` (${first.equation} ${first.name}, margin ${short(first.margin)})` : "") +
          ", the linearised loop is stable" + (zeta !== null ? ` (ζ = ${short(zeta)})` : "");
        badge("badge-warn", text, detail);
      } else if (rep.holds) {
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
    $("session-origin").textContent = S.followed ? "(started elsewhere)" : "";
    setStatus("starting");
    $("stop").disabled = false;
    S.paused = false; S.step = null; S.pauses = []; S.venting = null; S.ventingSeen = false; S.statuses = [];
    $("session-step").textContent = "–"; $("session-vented").textContent = "";
    setButtons(true);
    pollStatus(id);
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    ws = new WebSocket(withToken(`${proto}//${location.host}/api/sessions/${id}/stream?rate=${STREAM_RATE}`));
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
      S.latest = row; S.frames++; S.framesAll = (S.framesAll || 0) + 1;  // framesAll: over every session watched
      if (S.status === "starting" || S.status === "venting") setStatus("running");
      schedule();
    };
    ws.onclose = () => { if (!S.end && S.session === id) ended({ status: "disconnected" }); };
    viewLive();
  }
  function setStatus(s) {
    S.status = s;
    if (!S.statuses) S.statuses = [];
    if (S.statuses[S.statuses.length - 1] !== s) S.statuses.push(s);
    const el = $("session-status");
    el.textContent = s;
    el.className = "status-" + s;
  }
  function ended(msg) {
    S.end = msg;
    // never followed again (a poll's answer from before its end may still list it); a stream that broke
    // off ("disconnected") while its session runs on may be followed again
    if (msg.status !== "disconnected") endedIds.add(S.session);
    setStatus(msg.status);
    if (msg.error) $("err-form").textContent = msg.error;
    $("stop").disabled = true;
    $("start").disabled = false;
    S.paused = false;
    setButtons(false);
    schedule();
    loadRuns();
    showRun(S.session);  // its per-step metrics and events
    const id = S.session;  // a run that ended before the poll saw its venting wait: its snapshot has it
    api("GET", `/api/sessions/${id}`).then((r) => { if (r.ok && S.session === id) noteVented(r.data); });
  }
  function setButtons(on) {
    // a plan session's setpoint cannot be patched (409): set is for sessions without a plan
    $("set-theta").disabled = !on || S.planned; $("set-gamma").disabled = !on || S.planned;
    $("pause").disabled = !on || S.paused;
    $("resume").disabled = !on || !S.paused;
  }
  // The session's status (GET /api/sessions/{id}) while it runs: paused (by the user or a suspender)
  // and the plan step in force; the stream does not carry them.
  let pollTimer = null, cmdGen = 0;
  // a venting wait shorter than the poll's period is seen only after it: the answer keeps it (done, waited_s)
  function noteVented(st) {
    if (!(st && st.venting && st.venting.done && st.venting.waited_s > 0)) return;
    S.ventingSeen = true;
    $("session-vented").textContent = `· vented ${st.venting.waited_s.toFixed(1)} s first`;
  }
  function showPaused(st) {
    S.paused = !!st.paused;
    // a hardware rig's chambers still above the tare tolerance: the session waits, venting (no samples yet)
    if (st.venting) S.venting = st.venting;
    noteVented(st);
    if (st.status === "venting" && !S.end) {
      S.ventingSeen = true;
      setStatus("venting");
      $("session-step").textContent = `venting ${(st.venting && st.venting.waited_s || 0).toFixed(1)} s`;
      return;
    }
    if (st.step !== undefined && st.step !== null) { S.step = st.step; $("session-step").textContent = st.step; }
    if (!S.end) {
      setStatus(S.paused ? "paused" : (S.status === "paused" || S.status === "starting" ? "running" : S.status));
      setButtons(true);
    }
  }
  function pollStatus(id) {
    clearTimeout(pollTimer);
    const tick = async () => {
      if (S.session !== id || S.end) return;
      const gen = cmdGen;
      const r = await api("GET", `/api/sessions/${id}`);
      if (S.session !== id || S.end) return;
      if (r.ok && gen === cmdGen) showPaused(r.data);  // an answer a pause/resume has overtaken is dropped
      // faster while the session has not started (a hardware rig's venting wait is shown as it happens)
      pollTimer = setTimeout(tick, r.ok && ["starting", "venting"].includes(r.data.status) ? 150 : 500);
    };
    pollTimer = setTimeout(tick, 150);
  }
  async function pauseResume(what) {
    if (S.session == null || S.end) return;
    $("err-pause").textContent = "";
    cmdGen++;
    const r = await api("POST", `/api/sessions/${S.session}/${what}`);
    cmdGen++;
    if (!r.ok) { $("err-pause").textContent = `${what}: ` + window.softpneuApi.message(r.data, `HTTP ${r.status}`); return; }
    S.pauses.push({ what, answer: r.data });
    showPaused(r.data);
  }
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

  // -- sessions started elsewhere (a script's POST /api/sessions, an experiment's trial) -----------------
  // Live shows a running session: with none of its own running, the page follows the newest running
  // real-time one (a scripted run, realtime false, is over at simulation speed: its run page shows it);
  // with several running, #live-pick chooses. GET /api/sessions?active=true once a second, one in flight.
  const RUNNING = ["starting", "venting", "running"];
  const endedIds = new Set();  // sessions this page saw end
  let followBusy = false;
  async function pollRunning() {
    if (followBusy) return;
    followBusy = true;
    try {
      const r = await api("GET", "/api/sessions?active=true");
      if (r.ok) showRunning(r.data.sessions.filter((s) => s.realtime && RUNNING.includes(s.status) && !endedIds.has(s.id)));
    } catch (e) { /* the server away: the next poll tries again */ } finally {
      followBusy = false;
      setTimeout(pollRunning, 1000);
    }
  }
  function followSession(snap) {
    S.planned = !!snap.plan;
    S.followed = true;
    watch(snap.id, snap.plant);
  }
  function showRunning(list) {
    S.running = list.map((s) => s.id);  // newest first
    S.runningSnaps = Object.fromEntries(list.map((s) => [s.id, s]));
    const sel = $("live-pick");
    const key = list.map((s) => s.id).join(",");
    if (sel.dataset.key !== key) {
      sel.dataset.key = key;
      sel.replaceChildren(...list.map((s) => new Option(`${s.id}: ${s.controller}, ${s.rig}`, String(s.id))));
    }
    sel.hidden = list.length < 2;
    if (S.running.includes(S.session)) sel.value = String(S.session);
    const idle = S.session == null || S.end !== null;
    if (idle && list.length && !S.starting && window.softpneuRouter.page === "live") followSession(list[0]);
  }
  function pickSession() {
    const snap = (S.runningSnaps || {})[Number($("live-pick").value)];
    if (snap && snap.id !== S.session) followSession(snap);
  }

  // -- plots (uPlot) --------------------------------------------------------------------------------
  const COLORS = ["#1565c0", "#c62828", "#2e7d32", "#ef6c00", "#6a1b9a", "#00838f"];
  let plots = [];
  function groups() {
    const ch = S.channels;
    const spatial = S.plant === "spatial";
    return [
      { el: "plot-theta", title: "θ, θ* (rad)", series: ["theta", "theta_ref"].filter((c) => ch.includes(c)) },
      { el: "plot-gamma", title: "γ, γ* (rad)", series: spatial ? ["gamma", "gamma_ref"].filter((c) => ch.includes(c)) : [] },
      { el: "plot-pressure", title: "pressure (bar)", series: ch.filter((c) => /^P\d+$/.test(c)) },
      { el: "plot-command", title: "commands", series: ch.filter((c) => /^u\d+$/.test(c)) },
      // the controller's estimates: every channel after the base ones (softpneu.simulate.BASE_CHANNELS)
      { el: "plot-estimates", title: "estimates", series: ch.filter((c) => !BASE.includes(c)) },
    ];
  }
  // each live plot's size: the Live page's width, its height shared by the plots shown (Live fits the
  // screen without scrolling: four plots and the 3D view at 1280x800)
  function liveSize(n) {
    const box = $("live-plots");
    const width = Math.max(260, (box.clientWidth || 600) - 4);
    const top = box.getBoundingClientRect().top;
    const avail = window.innerHeight - Math.max(0, top) - 12;
    // uPlot adds its legend (about 30 px) to the canvas height
    return { width, height: Math.max(90, Math.floor(avail / Math.max(1, n)) - 34) };
  }
  function buildPlots() {
    for (const p of plots) p.plot.destroy();
    plots = [];
    const shown = groups().filter((g) => g.series.length);
    $("live-idle").hidden = shown.length > 0;
    const size = liveSize(shown.length);
    for (const g of groups()) {
      const el = $(g.el);
      el.innerHTML = "";
      el.hidden = !g.series.length;
      if (!g.series.length) continue;
      const opts = {
        width: size.width, height: size.height,
        scales: { x: { time: false } },
        axes: window.softpneuRouter.axes("t (s)", g.title, true),
        series: [{ label: "t" }].concat(g.series.map((c, i) => ({
          label: c, stroke: COLORS[i % COLORS.length], width: 1.5, dash: /_ref$/.test(c) ? [6, 4] : undefined,
        }))),
      };
      plots.push({ group: g, plot: new uPlot(opts, [[]].concat(g.series.map(() => [])), el) });
    }
    S.plots = Object.fromEntries(plots.map((p) => [p.group.el, p.group.series]));
    S.plotSize = size;
  }
  // the Live page's width is known only while it is shown: size the plots again then, and on a resize
  function resizePlots() {
    if (!plots.length || window.softpneuRouter.page !== "live") return;
    const size = liveSize(plots.length);
    for (const p of plots) p.plot.setSize(size);
    S.plotSize = size;
  }
  // the newest sample under the 3D view: the numbers the plots end on
  function readout() {
    const L = S.latest, el = $("live-readout");
    if (!L || !el) return;
    const keys = ["theta", "theta_ref"].concat(S.plant === "spatial" ? ["gamma", "gamma_ref"] : [])
      .concat(S.channels.filter((c) => /^P\d$|^u\d$/.test(c) && (S.plant === "spatial" || /1$/.test(c))));
    el.textContent = `session ${S.session} · ${S.status} · t ${L.t.toFixed(2)} s` + (S.step !== null && S.step !== undefined ? ` · step ${S.step}` : "") +
      " · " + keys.map((k) => `${k} ${Number(L[k]).toFixed(3)}`).join(" · ");
  }
  let pending = false;
  function schedule() {
    if (pending) return;
    pending = true;
    requestAnimationFrame(() => {
      pending = false;
      S.redraws++;
      for (const p of plots) p.plot.setData([S.buffers.t || []].concat(p.group.series.map((c) => S.buffers[c] || [])));
      if (S.latest) { $("session-t").textContent = S.latest.t.toFixed(2); readout(); }
    });
  }

  // -- 3D view (viser through the app's proxy at /viser/; PUT /api/view3d chooses what it shows) --------
  // The frame is put on another site than the page when the page is on loopback (127.0.0.1 <-> localhost,
  // the same server): Chromium renders a cross-site frame in a renderer process of its own (site
  // isolation), so viser's software-WebGL frames no longer take the page's main thread from the live
  // plots (bench/bench_panel.py). Another host name has no second name known here: the frame stays on
  // the page's origin, as it does with ?view3d=same.
  const OTHER_SITE = { "127.0.0.1": "localhost", "localhost": "127.0.0.1" };
  function view3dHost() {
    const other = OTHER_SITE[location.hostname];
    const same = new URLSearchParams(location.search).get("view3d") === "same";
    return other && !same ? other + (location.port ? ":" + location.port : "") : location.host;
  }
  function view3dUrl() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    const host = view3dHost();
    const ws = withToken(`${proto}//${host}/viser/ws`);
    // viser's client connects to its ?websocket= parameter (else to its own URL without the query)
    const origin = host === location.host ? "" : `${location.protocol}//${host}`;
    return origin + "/viser/?" + (token ? "token=" + encodeURIComponent(token) + "&" : "") + "websocket=" + encodeURIComponent(ws);
  }
  // Viser's client shows a "Software WebGL rendering detected" card (a Mantine notification) over a
  // quarter of the view on a machine without a GPU. web/view3d-quiet.js (added to viser's page by the
  // /viser/ proxy) removes it from within the frame and says so (a message, counted here); when the
  // frame is this page's origin the page sweeps it too. Viser's own connection state (its title bar) stays.
  const CARD_TITLES = ["Software WebGL rendering detected"];
  function quietView3d() {
    const frame = $("view3d-frame");
    let doc;
    try { doc = frame.contentDocument; } catch (e) { return; }
    if (!doc || !doc.body) return;
    const sweep = () => {
      for (const el of doc.querySelectorAll(".mantine-Notification-root, [class*='Notification-root']")) {
        if (CARD_TITLES.some((t) => (el.textContent || "").includes(t))) {
          const box = el.closest(".mantine-Notifications-notification, [class*='Notifications-notification']") || el;
          box.remove();
          S.view3dCards = (S.view3dCards || 0) + 1;
        }
      }
    };
    new MutationObserver(sweep).observe(doc.body, { childList: true, subtree: true });
    sweep();
  }
  async function viewSource(body) {
    const r = await api("PUT", "/api/view3d", body);
    if (r.ok) S.view3d = r.data;
    return r;
  }
  function viewLive() {
    S.replay = null;
    $("replay").hidden = true;
    $("view3d-mode").textContent = S.session != null ? `live, session ${S.session}` : "live (newest session)";
    $("view3d-live").disabled = true;
    return viewSource(S.session != null && !S.end ? { session: S.session } : {});
  }
  // Replay a stored run: the slider sends its time, at most one request in flight (the newest wins).
  // t and theta of the run (the run's page has them already; else read at 50 Hz)
  async function replay(run, t, th) {
    if (!t) {
      const r = await api("GET", `/api/runs/${run.id}/samples?channels=theta&every=${Math.max(1, Math.round((run.rate || 1000) / 50))}`);
      if (!r.ok) { $("compare-msg").textContent = `cannot replay run ${run.id} (HTTP ${r.status})`; return; }
      t = r.data.samples.t; th = r.data.samples.theta;
    }
    S.replay = { run: run.id, t, theta: th, t_max: t.length ? t[t.length - 1] : 0, answer: null, sent: 0 };
    const sl = $("replay-t");
    sl.min = 0; sl.max = S.replay.t_max; sl.value = 0;
    $("replay").hidden = false;
    $("replay-run").textContent = run.id;
    $("view3d-mode").textContent = `replay of run ${run.id}`;
    $("view3d-live").disabled = false;
    await sendReplay();
  }
  let replayBusy = false, replayAgain = false;
  async function sendReplay() {
    if (!S.replay) return;
    if (replayBusy) { replayAgain = true; return; }
    replayBusy = true;
    const t = Number($("replay-t").value);
    // readout from the page's 50 Hz copy of θ (the server draws its stored sample at or before t)
    const ts = S.replay.t;
    let lo = 0, hi = ts.length - 1;  // the sample at or before t (the server's rule), by bisection
    while (lo < hi) { const mid = (lo + hi + 1) >> 1; if (ts[mid] <= t) lo = mid; else hi = mid - 1; }
    const k = lo;
    $("replay-time").textContent = t.toFixed(2);
    $("replay-theta").textContent = ts.length ? Number(S.replay.theta[k]).toFixed(3) : "–";
    S.replay.t_now = t; S.replay.theta_now = ts.length ? S.replay.theta[k] : null; S.replay.index = k;
    const r = await viewSource({ run: S.replay.run, t });
    if (S.replay) { S.replay.answer = r.data; S.replay.sent++; }
    replayBusy = false;
    if (replayAgain) { replayAgain = false; sendReplay(); }
  }

  function replayAt(t) {
    if (!S.replay) return;
    $("replay-t").value = String(t);
    sendReplay();
  }
  // -- a run's page (web/runpage.js): filled when the page's session ends, shown at #/runs/ID ------------
  function showRun(id) {
    if (id == null || !window.softpneuRunPage) return;
    $("live-last-run").textContent = "run " + id;
    $("live-last-run").href = "#/runs/" + id;
    return window.softpneuRunPage.load(id);
  }

  // -- run history: filters (server), sort (client), tags, notes, delete --------------------------------
  function metric(v) {
    if (v === null || v === undefined) return "–";
    if (v === "inf") return "∞";
    return typeof v === "number" ? (Math.abs(v) >= 100 || Math.abs(v) < 1e-3 && v !== 0 ? v.toExponential(2) : v.toFixed(3)) : String(v);
  }
  function runsQuery() {
    const q = new URLSearchParams({ limit: "200" });
    const f = S.filters = {
      controller: $("f-controller").value, status: $("f-status").value, tag: $("f-tag").value.trim(),
      since: $("f-since").value, until: $("f-until").value,
    };
    if (f.controller) q.set("controller", f.controller);
    if (f.status) q.set("status", f.status);
    if (f.tag) q.set("tag", f.tag);
    if (f.since) q.set("since", f.since);                 // a date: from its start (UTC)
    if (f.until) {                                        // a date: up to its end, inclusive
      const d = new Date(f.until + "T00:00:00Z"); d.setUTCDate(d.getUTCDate() + 1);
      q.set("until", d.toISOString().slice(0, 10));
    }
    return q.toString();
  }
  function sortValue(run, key) {
    const m = run.metrics || {};
    let v;
    if (key === "theta_ref") v = run.setpoint && run.setpoint.theta;
    else if (key.startsWith("theta_")) v = m[key];
    else if (key === "tags") v = (run.tags || []).join(",");
    else v = run[key];
    if (v === "inf") return Infinity;
    return v === null || v === undefined ? null : v;
  }
  function sortedRuns() {
    const { key, dir } = S.sort;
    return S.runs.slice().sort((a, b) => {
      const x = sortValue(a, key), y = sortValue(b, key);
      if (x === null && y === null) return b.id - a.id;
      if (x === null) return 1;           // unknown values last, whatever the direction
      if (y === null) return -1;
      const c = typeof x === "number" && typeof y === "number" ? x - y : String(x).localeCompare(String(y));
      return c === 0 ? b.id - a.id : dir * c;
    });
  }
  function setSort(key) {
    S.sort = { key, dir: S.sort.key === key ? -S.sort.dir : (key === "id" || key === "created" ? -1 : 1) };
    renderRuns();
  }
  let runsSeq = 0;
  async function loadRuns() {
    const seq = ++runsSeq;
    const r = await api("GET", "/api/runs?" + runsQuery());
    if (seq !== runsSeq) return; // a newer filter is under way
    if (!r.ok) {
      const d = r.data && Array.isArray(r.data.detail) ? r.data.detail[0] : null;
      $("runs-total").textContent = "cannot list: " + (d ? `${(d.loc || []).slice(1).join(".")}: ${d.msg}` : `HTTP ${r.status}`);
      return;
    }
    S.runs = r.data.runs;
    S.runsTotal = r.data.total;
    $("runs-total").textContent = `${r.data.total} run${r.data.total === 1 ? "" : "s"}` +
      (r.data.total > r.data.runs.length ? ` (newest ${r.data.runs.length} shown)` : "");
    renderRuns();
    const known = new Set(r.data.runs.map((x) => x.id));
    for (const id of [...S.selected]) if (!known.has(id)) S.selected.delete(id);
    updateCompareButton();
    S.runsLoaded = (S.runsLoaded || 0) + 1;
  }
  function button(text, cls, title, onclick) {
    const b = document.createElement("button");
    b.type = "button"; b.textContent = text; b.className = cls; b.title = title;
    b.addEventListener("click", onclick);
    return b;
  }
  // An editable cell: click "edit", change, Enter or "save" sends PATCH /api/runs/{id}; Escape cancels.
  function editableCell(run, field) {
    const td = document.createElement("td");
    td.className = "edit-" + field;
    const show = () => {
      td.innerHTML = "";
      const span = document.createElement("span");
      span.className = "value";
      span.textContent = field === "tags" ? (run.tags || []).join(", ") : (run.notes || "");
      td.appendChild(span);
      td.appendChild(button("✎", "edit", field === "tags" ? "edit tags (comma-separated)" : "edit notes", edit));
    };
    const edit = () => {
      td.innerHTML = "";
      const inp = document.createElement(field === "tags" ? "input" : "textarea");
      inp.className = "editor";
      inp.value = field === "tags" ? (run.tags || []).join(", ") : (run.notes || "");
      const err = document.createElement("span");
      err.className = "err";
      const save = async () => {
        const body = field === "tags"
          ? { tags: inp.value.split(",").map((x) => x.trim()).filter((x) => x) }
          : { notes: inp.value };
        const r = await api("PATCH", `/api/runs/${run.id}`, body);
        if (!r.ok) {
          const d = r.data && Array.isArray(r.data.detail) ? r.data.detail[0] : null;
          err.textContent = d ? d.msg : `HTTP ${r.status}`;
          return;
        }
        run.tags = r.data.tags; run.notes = r.data.notes;
        S.edited = (S.edited || 0) + 1;
        show();
      };
      inp.addEventListener("keydown", (e) => {
        if (e.key === "Enter" && (field === "tags" || e.ctrlKey)) { e.preventDefault(); save(); }
        if (e.key === "Escape") { e.preventDefault(); show(); }
      });
      td.appendChild(inp);
      td.appendChild(button("save", "save", "PATCH /api/runs/{id}", save));
      td.appendChild(err);
      inp.focus();
    };
    show();
    return td;
  }
  async function deleteRun(run) {
    // confirmation first: the run, its samples and events are gone for good
    if (!window.confirm(`Delete run ${run.id} (${run.controller}, ${run.status}, ${run.samples || 0} samples)? This cannot be undone.`)) return;
    const r = await api("DELETE", `/api/runs/${run.id}`);
    if (!r.ok) {
      const d = r.data && Array.isArray(r.data.detail) ? r.data.detail[0] : null;
      $("runs-total").textContent = `cannot delete run ${run.id}: ` + (d ? d.msg : `HTTP ${r.status}`);
      return;
    }
    S.deleted.push(run.id);
    S.selected.delete(run.id);
    await loadRuns();
  }
  function renderRuns() {
    document.querySelectorAll("#runs th[data-sort]").forEach((th) => {
      th.classList.toggle("sorted", th.dataset.sort === S.sort.key);
      th.dataset.dir = th.dataset.sort === S.sort.key ? (S.sort.dir > 0 ? "asc" : "desc") : "";
    });
    const tb = $("runs").querySelector("tbody");
    tb.innerHTML = "";
    for (const run of sortedRuns()) {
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
        if (i === 0) {
          // the run's page: its plots, events, per-step metrics (#/runs/ID)
          const a = document.createElement("a");
          a.href = "#/runs/" + run.id; a.textContent = c; a.className = "run-link"; a.title = "this run's page";
          td.appendChild(a);
          tr.appendChild(td);
          return;
        }
        td.textContent = c === undefined ? "–" : c;
        if (i === 4) td.className = "status-" + run.status;
        else if (i >= 5) td.className = "num";
        tr.appendChild(td);
      });
      tr.appendChild(editableCell(run, "tags"));
      tr.appendChild(editableCell(run, "notes"));
      const act = document.createElement("td");
      act.className = "actions";
      act.appendChild(button("▶ 3D", "replay", "this run's page, replayed in the 3D view",
        () => window.softpneuRouter.go("#/runs/" + run.id)));
      act.appendChild(button("delete", "delete", "DELETE /api/runs/{id} (asks first)", () => deleteRun(run)));
      tr.appendChild(act);
      tb.appendChild(tr);
    }
  }

  // -- comparison (GET /api/compare): one plot per channel, shared cursor, CSV of what is shown ----------
  function updateCompareButton() {
    const n = S.selected.size;
    $("compare-runs").disabled = n < 2;
    $("compare-msg").textContent = n ? `${n} selected` : "";
  }
  let comparePlots = [];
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
  const CH_TITLE = { theta: "θ (rad)", theta_ref: "θ* (rad)", gamma: "γ (rad)", gamma_ref: "γ* (rad)",
    P1: "P1 (bar)", P2: "P2 (bar)", u1: "u1", u2: "u2" };
  // CSV of exactly what is compared: the common time base and one column per run and channel
  // (empty where the run has no sample, i.e. null in the answer).
  function compareCsv(data) {
    const ids = data.runs.map((x) => String(x.id));
    const cols = [];
    for (const c of data.channels) for (const id of ids) cols.push([`run${id}_${c}`, data.series[id][c]]);
    const lines = [`# softpneu compare: runs ${ids.join(",")}; align=${data.align}; dt=${data.dt}`,
      [data.align === "setpoint" ? "t_since_setpoint" : "t"].concat(cols.map((c) => c[0])).join(",")];
    for (let i = 0; i < data.t.length; i++) {
      const row = [String(data.t[i])];
      for (const [, v] of cols) row.push(v[i] === null || v[i] === undefined ? "" : String(v[i]));
      lines.push(row.join(","));
    }
    return lines.join("\n") + "\n";
  }
  function downloadCsv() {
    if (!S.compare) return;
    const blob = new Blob([S.compare.csv], { type: "text/csv" });
    const a = document.createElement("a");
    a.href = URL.createObjectURL(blob);
    a.download = `compare-${S.compare.runs.join("-")}-${S.compare.data.align}.csv`;
    document.body.appendChild(a);
    a.click();
    setTimeout(() => { URL.revokeObjectURL(a.href); a.remove(); }, 1000);
  }
  // The comparison's address: #/compare?runs=3,4,7&align=start|setpoint|step[&step=N]&channels=theta,P1
  function compareAddress(ids) {
    const channels = [...document.querySelectorAll(".cmp-ch:checked")].map((x) => x.value);
    const q = new URLSearchParams({ runs: ids.join(","), align: $("cmp-align").value });
    if ($("cmp-align").value === "step") q.set("step", String(Math.max(0, Math.round(Number($("cmp-step").value) || 0))));
    if (channels.length && channels.join(",") !== "theta") q.set("channels", channels.join(","));
    return "#/compare?" + q.toString().replace(/%2C/g, ",");
  }
  // the Runs page's Compare button, and the Compare page's update: a new address, which compares
  function compare() {
    const onPage = window.softpneuRouter.page === "compare";
    const ids = onPage && S.compareRoute ? S.compareRoute : [...S.selected].sort((a, b) => a - b);
    if (ids.length < 2) { $("compare-msg").textContent = "tick at least two runs"; return; }
    if (![...document.querySelectorAll(".cmp-ch:checked")].length) { $("compare-msg").textContent = "choose at least one channel"; return; }
    window.softpneuRouter.go(compareAddress(ids));
  }
  // #/compare?...: the form set from the address, then the comparison it names
  function compareRoute(route) {
    const q = route.query;
    const ids = (q.get("runs") || "").split(",").map(Number).filter((x) => Number.isInteger(x) && x > 0);
    $("compare-empty").hidden = ids.length >= 2;
    if (ids.length < 2) return;
    const channels = (q.get("channels") || "theta").split(",").filter((x) => x);
    document.querySelectorAll(".cmp-ch").forEach((cb) => { cb.checked = channels.includes(cb.value); });
    const align = ["start", "setpoint", "step"].includes(q.get("align")) ? q.get("align") : "start";
    $("cmp-align").value = align;
    if (q.get("step") !== null) $("cmp-step").value = q.get("step");
    $("cmp-step").disabled = align !== "step";
    S.compareRoute = ids;
    const key = route.path;
    if (S.compare && S.compare.address === key) return;  // already drawn (back to the same address)
    compareRuns(ids, channels.filter((c) => CH_TITLE[c] || c), align, Number($("cmp-step").value) || 0, key);
  }
  let compareSeq = 0;
  async function compareRuns(ids, channels, align, step, address) {
    const seq = ++compareSeq;
    $("compare-msg").textContent = "comparing…";
    const q = `runs=${ids.join(",")}&channels=${channels.join(",")}&align=${align}` + (align === "step" ? `&step=${step}` : "");
    const r = await api("GET", `/api/compare?${q}`);
    if (seq !== compareSeq) return;
    if (!r.ok) {
      const d = r.data && Array.isArray(r.data.detail) ? r.data.detail[0] : null;
      $("compare-msg").textContent = "cannot compare: " + (d ? d.msg : `HTTP ${r.status}`);
      $("compare-title").textContent = "cannot compare: " + (d ? d.msg : `HTTP ${r.status}`);
      return;
    }
    const data = r.data;
    const runIds = data.runs.map((x) => x.id);
    const labels = data.runs.map((x) => `run ${x.id} (${x.controller})`);
    $("compare-out").hidden = false;
    $("compare-title").textContent = `runs ${runIds.join(", ")} · align ${data.align}` + (data.align === "step" ? ` ${step}` : "") + ` · dt ${data.dt} s`;
    $("compare-link").href = address;
    const box = $("plot-compare");
    for (const p of comparePlots) p.destroy();
    comparePlots = [];
    box.innerHTML = "";
    const width = Math.max(400, (box.clientWidth || 900) - 10);
    const xlabel = data.align === "setpoint" ? "t since the setpoint change (s)"
      : data.align === "step" ? `t since plan step ${step} (s)` : "t since start (s)";
    const height = Math.max(130, Math.min(220, Math.floor((window.innerHeight - 380) / data.channels.length) - 30));
    for (const c of data.channels) {
      const el = document.createElement("div");
      el.className = "plot"; el.dataset.channel = c;
      box.appendChild(el);
      const last = c === data.channels[data.channels.length - 1];
      comparePlots.push(new uPlot({
        width, height: height + (last ? 20 : 0),
        scales: { x: { time: false } },
        // one cursor for every compare plot: hovering one shows the same time in all
        cursor: { sync: { key: "softpneu-compare", setSeries: true } },
        axes: window.softpneuRouter.axes(xlabel, CH_TITLE[c] || c, !last),
        legend: { show: c === data.channels[0] },
        series: [{ label: "t" }].concat(labels.map((l, i) => ({ label: l, stroke: COLORS[i % COLORS.length], width: 1.5 }))),
      }, [data.t].concat(runIds.map((id) => data.series[String(id)][c])), el));
    }
    fillTable("compare-differ", runIds, Object.entries(data.differ || {}));
    document.querySelectorAll("#compare-differ tbody tr[data-name]").forEach((tr) => tr.classList.add("differs"));
    fillTable("compare-metrics", runIds, Object.entries(data.metrics || {}));
    const best = markBest(runIds, data.metrics || {});
    S.compare = {
      runs: runIds, data, series: labels, channels: data.channels, differ: Object.keys(data.differ || {}), xlabel,
      csv: compareCsv(data), cursors: () => comparePlots.map((p) => p.cursor.idx), address, best,
    };
    $("compare-msg").textContent = `${S.selected.size} selected`;
  }
  // The best value of each metric row: the smallest magnitude (times, overshoot, errors, IAE, vibration:
  // less is better for every metric the server computes); ties all marked, infinities never best.
  function markBest(ids, metrics) {
    const best = {};
    for (const [name, byRun] of Object.entries(metrics)) {
      const vals = ids.map((id) => byRun[String(id)]).map((v) => (typeof v === "number" && Number.isFinite(v) ? Math.abs(v) : null));
      const finite = vals.filter((v) => v !== null);
      if (finite.length < 2) continue;
      const m = Math.min(...finite);
      if (finite.every((v) => v === m)) continue;  // all equal: nothing to mark
      best[name] = ids.filter((id, i) => vals[i] === m);
      const tr = document.querySelector(`#compare-metrics tbody tr[data-name="${CSS.escape(name)}"]`);
      if (!tr) continue;
      tr.querySelectorAll("td").forEach((td, i) => { if (vals[i] === m) { td.classList.add("best"); td.title = "best of the row"; } });
    }
    return best;
  }

  // -- start-up -------------------------------------------------------------------------------------
  async function init() {
    $("start-form").addEventListener("submit", start);
    $("stop").addEventListener("click", stop);
    $("pause").addEventListener("click", () => pauseResume("pause"));
    $("resume").addEventListener("click", () => pauseResume("resume"));
    $("stop-all").addEventListener("click", stopAll);
    $("refresh-runs").addEventListener("click", loadRuns);
    $("compare-runs").addEventListener("click", compare);
    $("set-theta").addEventListener("click", setSetpoint);
    $("set-gamma").addEventListener("click", setSetpoint);
    $("start-form").addEventListener("input", scheduleCheck);
    $("start-form").addEventListener("change", scheduleCheck);
    $("plant").addEventListener("change", fillControllers);
    $("controller").addEventListener("change", fillGains);
    document.querySelectorAll("#runs th[data-sort]").forEach((th) => th.addEventListener("click", () => setSort(th.dataset.sort)));
    let filterTimer = null;
    const refilter = () => { clearTimeout(filterTimer); filterTimer = setTimeout(loadRuns, 200); };
    $("run-filters").addEventListener("input", refilter);
    $("run-filters").addEventListener("change", refilter);
    $("run-filters").addEventListener("submit", (e) => { e.preventDefault(); loadRuns(); });
    $("f-clear").addEventListener("click", () => { $("run-filters").reset(); loadRuns(); });
    $("cmp-apply").addEventListener("click", compare);
    $("cmp-align").addEventListener("change", compare);
    $("cmp-step").addEventListener("change", compare);
    window.softpneuRouter.on("compare", compareRoute);
    window.softpneuRouter.on("live", () => requestAnimationFrame(resizePlots));
    window.addEventListener("resize", resizePlots);
    S.stopSession = stop;
    Object.assign(S, { replayRun: replay, replayAt, viewLive, watchSession: watch, metric, editableCell, COLORS, CH_TITLE });
    $("cmp-csv").addEventListener("click", downloadCsv);
    $("replay-t").addEventListener("input", sendReplay);
    $("view3d-live").addEventListener("click", viewLive);
    $("view3d-frame").addEventListener("load", quietView3d);
    window.addEventListener("message", (e) => {
      if (e.source === $("view3d-frame").contentWindow && e.data && e.data.softpneu === "view3d-card") {
        S.view3dCards = (S.view3dCards || 0) + 1;
      }
    });
    // ?view3d=0: no 3D view until asked (a browser without a GPU renders it in software)
    if (new URLSearchParams(location.search).get("view3d") === "0") {
      $("view3d-frame").hidden = true;
      $("view3d-show").hidden = false;
      $("view3d-show").addEventListener("click", () => {
        $("view3d-show").hidden = true; $("view3d-frame").hidden = false; $("view3d-frame").src = view3dUrl();
      });
    } else {
      $("view3d-frame").src = view3dUrl();
    }
    let meta;
    try { meta = await window.softpneuApi.meta(); } catch (e) { $("conn").textContent = e.message; return; }
    BASE = meta.channels;
    S.meta = meta;
    const [r, pr, root] = await Promise.all([api("GET", "/api/controllers"), api("GET", "/api/presets"), api("GET", "/api")]);
    if (!r.ok) { $("conn").textContent = `cannot load the controllers (HTTP ${r.status})`; return; }
    S.catalogue = r.data;
    // rig kinds: the "rigs" of GET /api when it has them, else of GET /api/presets
    S.rigs = (root.ok && root.data && root.data.rigs) || (pr.ok && pr.data && pr.data.rigs) || ["sim"];
    S.rigs = S.rigs.map((k) => (typeof k === "string" ? k : k.name || k.kind || String(k)));
    for (const k of S.rigs) $("rig").add(new Option(k, k));
    for (const c of [...new Set(S.catalogue.controllers.map((c) => c.name))]) $("f-controller").add(new Option(c, c));
    for (const st of meta.statuses) $("f-status").add(new Option(st, st));
    fillPlants();
    $("plant").value = "planar";
    fillControllers();
    $("conn").textContent = location.host;
    await loadRuns();
    const v = await api("GET", "/api/view3d");  // one view per server: say what it shows now
    if (v.ok && !S.replay) {
      S.view3d = v.data;
      const src = v.data.source || {};
      $("view3d-mode").textContent = src.kind === "replay" ? `replay of run ${src.run} (chosen elsewhere)`
        : src.session != null ? `live, session ${src.session}` : "live (newest session)";
    }
    scheduleCheck();
    $("live-pick").addEventListener("change", pickSession);
    pollRunning();
    S.ready = true;
  }
  init();
})();
