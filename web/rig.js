// The rig page (#/rig) and the header's rig state (docs/panel.md, "Rig"): the rig's state while no
// session runs on it (GET /api/rigs/KIND/state: connected, pressures, servo positions, the soft and hard
// limits, a latched trip, the watchdog), polled at 2 Hz on the rig page and 1 Hz elsewhere (at most
// one request in flight, so never above 5 Hz), and Clear fault (POST /api/rigs/KIND/clear-fault) with
// the device's refusal shown. Plain script, no build: window.softpneuRig.
(function () {
  "use strict";
  const $ = (id) => document.getElementById(id);
  const API = window.softpneuApi;
  const router = window.softpneuRouter;
  const state = { kind: null, state: null, polls: 0, cleared: [], refusal: null, error: null, period_ms: null };
  window.softpneuRig = state;

  function num(x, d) { return typeof x === "number" && Number.isFinite(x) ? x.toFixed(d === undefined ? 3 : d) : "–"; }
  function chosen() {
    // the rig page's own choice, else the session form's rig
    if (router.page === "rig" && $("rig-kind").value) return $("rig-kind").value;
    return ($("rig") && $("rig").value) || "sim";
  }
  function plant() { return ($("plant") && $("plant").value) || "planar"; }

  // -- the header: the rig's live state, and this page's session -------------------------------------------
  function header(st) {
    const el = $("rig-state");
    const S = window.softpneu || {};
    const bits = [`rig ${st.kind}`];
    let cls = "rig-state";
    if (st.busy) {
      bits.push(`session ${st.busy} ${st.status || ""}`.trim());
      cls += st.status === "venting" ? " venting" : " busy";
    } else if (st.simulated) bits.push("simulated");
    else if (!st.connected) bits.push("not connected");
    else {
      bits.push(st.armed ? "ARMED" : "disarmed");
      if (st.trip) { bits.push("TRIP LATCHED"); cls += " trip"; }
    }
    if (Array.isArray(st.pressures) && st.pressures.length) bits.push(st.pressures.map((p, i) => `P${i + 1} ${num(p, 2)}`).join(" "));
    if (st.connected && !st.busy && st.vented === false) bits.push("venting");
    if (S.session != null && !S.end && S.status && S.session !== st.busy) bits.push(`this page: session ${S.session} ${S.status}`);
    el.className = cls;
    el.textContent = bits.join(" · ");
  }

  // -- the rig page --------------------------------------------------------------------------------------------
  function row(tb, name, value, cls) {
    const tr = document.createElement("tr");
    tr.dataset.name = name;
    const th = document.createElement("th"); th.textContent = name;
    const td = document.createElement("td"); td.textContent = value;
    if (cls) td.className = cls;
    tr.append(th, td);
    tb.appendChild(tr);
  }
  function page(st) {
    const tb = $("rig-table").querySelector("tbody");
    tb.replaceChildren();
    $("rig-summary").textContent = st.description || "";
    row(tb, "connected", st.simulated ? "simulated (no device)" : st.busy ? `in use by session ${st.busy}` : st.connected ? `yes (${st.port})` : `no${st.error ? ": " + st.error : ""}`);
    if (st.busy) row(tb, "session", `${st.busy}: ${st.status}` + (st.venting ? `, venting ${num(st.venting.waited_s, 1)} s (${(st.venting.gauge || []).map((g) => num(g)).join(", ")} bar gauge)` : ""));
    if (st.firmware !== undefined) row(tb, "firmware", String(st.firmware));
    const ps = st.pressures || [];
    ps.forEach((p, i) => row(tb, `pressure P${i + 1}`, `${num(p)} bar` + (st.gauge ? ` (${st.gauge[i] >= 0 ? "+" : ""}${num(st.gauge[i])} gauge)` : "")));
    (st.servo || []).forEach((x, i) => row(tb, `servo ${i + 1}`, `${num(100 * x, 1)} % (${st.servo_us[i]} us)`));
    if (st.soft_limit !== undefined) row(tb, "soft limit", `${st.soft_limit} bar (the host disarms above)`);
    if (st.hard_limit !== undefined) row(tb, "hard limit", `${st.hard_limit} bar (the device trips and latches above)`);
    if (st.tare_tolerance !== undefined) row(tb, "tare tolerance", `±${st.tare_tolerance} bar gauge; a session waits (venting) up to ${st.rest_timeout_s} s for it`);
    if (st.vented !== undefined) row(tb, "vented", st.vented ? "yes: a session tares at once" : "no: a session waits, venting", st.vented ? "" : "status-venting");
    if (st.armed !== undefined) row(tb, "armed", st.armed ? "yes" : "no");
    if (st.trip !== undefined) row(tb, "trip latched", st.trip ? "YES: vent, then Clear fault" : "no", st.trip ? "status-failed" : "");
    if (st.watchdog_ms !== undefined) row(tb, "watchdog", `${st.watchdog_ms} ms` + (st.watchdog_tripped ? " (it closed the valves; the next ARM clears it)" : ", not tripped"));
    if (st.flags !== undefined) row(tb, "flags", st.flags);
    bars(st);
    $("rig-clear").disabled = !!(st.simulated || st.busy);
  }
  function bars(st) {
    const box = $("rig-bars");
    box.replaceChildren();
    const ps = st.pressures || [];
    if (!ps.length || !st.hard_limit) return;
    const lo = 1.0 - 0.05, hi = st.hard_limit + 0.15;
    const pct = (p) => `${Math.max(0, Math.min(100, (100 * (p - lo)) / (hi - lo)))}%`;
    ps.forEach((p, i) => {
      const label = document.createElement("div");
      label.className = "bar-label";
      label.textContent = `P${i + 1} = ${num(p)} bar (1 bar … ${st.hard_limit} bar)`;
      const bar = document.createElement("div");
      bar.className = "bar";
      bar.dataset.chamber = i + 1;
      const add = (cls, style) => { const d = document.createElement("div"); d.className = cls; Object.assign(d.style, style); bar.appendChild(d); };
      if (st.tare_tolerance) add("tare", { left: pct(1 - st.tare_tolerance), width: `calc(${pct(1 + st.tare_tolerance)} - ${pct(1 - st.tare_tolerance)})` });
      add("fill", { width: pct(p) });
      add("limit soft", { left: pct(st.soft_limit) });
      add("limit hard", { left: pct(st.hard_limit) });
      box.append(label, bar);
    });
  }

  // -- polling: one request at a time; 2 Hz on the rig page, 1 Hz elsewhere ---------------------------------
  let timer = null, busy = false;
  async function poll() {
    clearTimeout(timer);
    if (busy) return;
    busy = true;
    const kind = chosen();
    try {
      const r = await API.request("GET", `/api/rigs/${encodeURIComponent(kind)}/state?plant=${plant()}`);
      if (r.ok) {
        state.kind = kind; state.state = r.data; state.error = null; state.polls++;
        header(r.data);
        if (router.page === "rig") page(r.data);
      } else {
        state.error = API.message(r.data, "HTTP " + r.status);
        $("rig-state").textContent = `rig ${kind}: ${state.error}`;
      }
    } catch (e) {
      state.error = String(e);
    } finally {
      busy = false;
      // an emulator's device is started on its first read: no polling of it from the header until chosen
      state.period_ms = router.page === "rig" ? 500 : 1000;
      timer = setTimeout(poll, state.period_ms);
    }
  }

  async function clearFault() {
    const kind = chosen();
    const msg = $("rig-clear-msg");
    msg.className = ""; msg.textContent = "clearing…";
    const r = await API.request("POST", `/api/rigs/${encodeURIComponent(kind)}/clear-fault?plant=${plant()}`);
    if (!r.ok) {
      state.refusal = API.message(r.data, "HTTP " + r.status);
      msg.className = "refused"; msg.textContent = "refused: " + state.refusal;
      return;
    }
    state.cleared.push(r.data);
    msg.className = "muted"; msg.textContent = r.data.message;
    poll();
  }

  function fillKinds() {
    const rigs = (window.softpneu && window.softpneu.rigs) || [];
    const sel = $("rig-kind");
    if (sel.options.length || !rigs.length) return;
    for (const k of rigs) sel.add(new Option(k, k));
    sel.value = ($("rig") && $("rig").value) || rigs[0];
  }
  router.on("rig", (route) => {
    const tries = () => { fillKinds(); if (!$("rig-kind").options.length) setTimeout(tries, 200); else { const k = route.query.get("kind"); if (k) $("rig-kind").value = k; poll(); } };
    tries();
  });
  $("rig-kind").addEventListener("change", () => { router.go("#/rig?kind=" + encodeURIComponent($("rig-kind").value), true); });
  $("rig-clear").addEventListener("click", clearFault);
  document.addEventListener("change", (e) => { if (e.target && (e.target.id === "rig" || e.target.id === "plant")) poll(); });
  Object.assign(state, { poll, clearFault });
  // the first read once the page knows its rigs
  const start = () => { if (window.softpneu && window.softpneu.ready) poll(); else setTimeout(start, 200); };
  start();
})();
