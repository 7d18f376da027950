// hexa dashboard page: SSE samples -> Plotly.extendTraces, redraws throttled by
// requestAnimationFrame (<= 30 fps). Read-only.
"use strict";
(function () {
  const WINDOW_POINTS = 900;      // sliding window per trace (~18 s at 50 Hz)
  const FRAME_MS = 33;            // redraw at most ~30 fps
  const STALE_MS = 500;           // no state sample for this long -> stale
  const STATE_AGE_MS = 100;       // status.state_age_ms above this -> stale
  const TANK_LOW_FRAC = 0.10;     // tank within 10 % of (E+ - E-) above E- -> alert
  const EXCESS_WARN_J = 0.01;     // passivity margin above this -> warning
  const params = new URLSearchParams(location.search);
  const BENCH = params.get("bench") === "1";   // bench: state.t is wall-clock seconds
  const $ = (id) => document.getElementById(id);

  const ROTOR_COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b"];
  // plot name -> {div, title, yTitle, traces: [name, color, dash, yaxis?]}
  const PLOTS = {
    force: { div: "plot-force", title: "Normal force", yTitle: "N", traces: [
      ["actual (plant truth)", "#1f77b4", "solid"], ["estimate", "#ff7f0e", "dash"],
      ["command", "#111111", "dot"]] },
    energy: { div: "plot-energy", title: "Energy tank", yTitle: "J", y2Title: "passivity excess J (≤0 ok)", traces: [
      ["tank", "#2ca02c", "solid"], ["E⁻", "#c81e1e", "dash"], ["E⁺", "#6b7385", "dash"],
      ["excess (right axis)", "#9467bd", "solid", "y2"]] },
    rotors: { div: "plot-rotors", title: "Rotor thrust", yTitle: "N", traces:   // limit drawn first, under the rotors
      [["limit", "#c81e1e", "dash"]].concat(ROTOR_COLORS.map((c, i) => ["rotor " + (i + 1), c, "solid"])) },
    pos: { div: "plot-pos", title: "Position (NED)", yTitle: "m", traces: [
      ["north", "#1f77b4", "solid"], ["east", "#2ca02c", "solid"], ["down", "#d62728", "solid"]] },
    att: { div: "plot-att", title: "Attitude (FRD to NED)", yTitle: "deg", traces: [
      ["roll", "#1f77b4", "solid"], ["pitch", "#2ca02c", "solid"], ["yaw", "#d62728", "solid"]] },
  };

  const RAD2DEG = 180 / Math.PI;
  function euler(q) {   // w, x, y, z -> roll, pitch, yaw (ZYX), degrees
    const [w, x, y, z] = q;
    const sp = Math.max(-1, Math.min(1, 2 * (w * y - z * x)));
    return [Math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)) * RAD2DEG,
            Math.asin(sp) * RAD2DEG,
            Math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z)) * RAD2DEG];
  }

  // topic -> list of [plot, y values] for one sample
  const EXTRACT = {
    state: (d) => [["pos", d.pos], ["att", euler(d.quat)]],
    force: (d) => [["force", [d.f_true, d.f_est, d.f_cmd]]],
    energy: (d) => [["energy", [d.tank_J, d.tank_min_J, d.tank_max_J, d.excess_J]]],
    rotors: (d) => [["rotors", [d.limit_N].concat(d.thrust)]],
  };

  // ---- page state --------------------------------------------------------
  let selected = params.get("vehicle") || "";
  let live = [];
  let es = null;
  let connected = false;
  let latest = {};            // topic -> last sample data
  let lastStateArrival = 0;   // performance.now() of last state sample
  let lastT = -Infinity;      // flight time of last state, to detect restarts
  let pending = {};           // plot -> {x: [[]...], y: [[]...]}
  let drawnLagRing = [], e2eRing = [];
  let pendingLags = [], pendingE2e = [];
  const stats = { samples: 0, draws: 0, lagMs: null, e2eMs: null, alerts: [], plotMs: {} };
  window.hexaDash = stats;

  function emptyPending() {
    pending = {};
    for (const [name, p] of Object.entries(PLOTS)) {
      pending[name] = { x: p.traces.map(() => []), y: p.traces.map(() => []) };
    }
  }

  function layoutFor(p) {
    const l = {
      title: { text: p.title, font: { size: 14 }, x: 0.01, xanchor: "left" },
      margin: { l: 50, r: p.y2Title ? 60 : 12, t: 30, b: 32 },
      showlegend: true,
      legend: { orientation: "h", x: 1, xanchor: "right", y: 1.02, yanchor: "bottom", font: { size: 10 } },
      xaxis: { title: { text: "flight time (s)", font: { size: 11 } } },
      yaxis: { title: { text: p.yTitle, font: { size: 11 } }, zeroline: true },
      uirevision: "keep",
    };
    if (p.y2Title) {
      l.yaxis2 = { title: { text: p.y2Title, font: { size: 11 } }, overlaying: "y", side: "right",
                   zeroline: true, zerolinecolor: "#9467bd", showgrid: false };
    }
    return l;
  }

  function initPlots() {
    for (const p of Object.values(PLOTS)) {
      const traces = p.traces.map(([name, color, dash, yaxis]) => ({
        x: [], y: [], name, type: "scatter", mode: "lines", yaxis: yaxis || "y",
        line: { color, dash, width: dash === "solid" ? 1.6 : 1.3 },
        connectgaps: false,
      }));
      Plotly.newPlot(p.div, traces, layoutFor(p),
                     { displayModeBar: false, responsive: true, staticPlot: false });
    }
    emptyPending();
  }

  function resetData() {
    latest = {};
    lastStateArrival = 0;
    lastT = -Infinity;
    initPlots();
  }

  // ---- samples -------------------------------------------------------------
  function onSample(s) {
    if (selected && s.v !== selected) return;
    if (!selected) { selected = s.v; renderSelector(); }
    const d = s.d;
    stats.samples++;
    if (s.k === "state") {
      if (d.t < lastT - 1.0) resetData();   // flight restarted
      lastT = d.t;
      lastStateArrival = performance.now();
      if (BENCH) pendingE2e.push(d.t * 1000);
    }
    latest[s.k] = d;
    pendingLags.push(s.rx);
    const ex = EXTRACT[s.k];
    if (!ex) return;
    for (const [plot, ys] of ex(d)) {
      const buf = pending[plot];
      for (let i = 0; i < ys.length; i++) {
        buf.x[i].push(d.t);
        buf.y[i].push(ys[i]);
        if (buf.x[i].length > WINDOW_POINTS) { buf.x[i].shift(); buf.y[i].shift(); }
      }
    }
  }

  function connect() {
    if (es) es.close();
    const url = "events" + (selected ? "?vehicle=" + encodeURIComponent(selected) : "");
    es = new EventSource(url);
    es.onopen = () => { connected = true; };
    es.onerror = () => { connected = false; };
    es.addEventListener("vehicles", (ev) => {
      const doc = JSON.parse(ev.data);
      live = doc.vehicles || [];
      $("dbg-bad").textContent = doc.bad_packets || 0;
      if (!selected && live.length) { selected = live[0]; resetData(); connect(); }
      renderSelector();
    });
    es.addEventListener("batch", (ev) => {
      connected = true;
      for (const s of JSON.parse(ev.data)) onSample(s);
    });
  }

  function renderSelector() {
    const sel = $("vehicle");
    const ids = live.slice();
    if (selected && !ids.includes(selected)) ids.push(selected);
    const want = ids.map((v) => v + (live.includes(v) ? "" : " (offline)")).join("|");
    if (sel.dataset.ids !== want) {
      sel.innerHTML = "";
      if (!ids.length) sel.add(new Option("(none live)", ""));
      for (const v of ids) sel.add(new Option(v + (live.includes(v) ? "" : " (offline)"), v));
      sel.dataset.ids = want;
    }
    sel.value = selected;
  }

  $("vehicle").addEventListener("change", (ev) => {
    selected = ev.target.value;
    const u = new URL(location.href);
    if (selected) u.searchParams.set("vehicle", selected); else u.searchParams.delete("vehicle");
    history.replaceState(null, "", u);
    resetData();
    connect();
  });

  // ---- drawing ---------------------------------------------------------------
  function median(a) {
    if (!a.length) return null;
    const b = a.slice().sort((p, q) => p - q);
    return b[b.length >> 1];
  }

  function drawPlots() {
    let drew = false;
    for (const [name, p] of Object.entries(PLOTS)) {
      const buf = pending[name];
      if (!buf.x[0].length) continue;
      const t0 = performance.now();
      Plotly.extendTraces(p.div, { x: buf.x, y: buf.y }, p.traces.map((_, i) => i), WINDOW_POINTS);
      const dt = performance.now() - t0;
      stats.plotMs[name] = stats.plotMs[name] === undefined ? dt : 0.9 * stats.plotMs[name] + 0.1 * dt;
      buf.x = p.traces.map(() => []);
      buf.y = p.traces.map(() => []);
      drew = true;
    }
    const now = Date.now();
    for (const rx of pendingLags) drawnLagRing.push(now - rx);
    for (const t of pendingE2e) e2eRing.push(now - t);
    pendingLags = []; pendingE2e = [];
    if (drawnLagRing.length > 300) drawnLagRing = drawnLagRing.slice(-300);
    if (e2eRing.length > 300) e2eRing = e2eRing.slice(-300);
    if (drew) stats.draws++;
  }

  const fmt = (v, n = 2) => (v === null || v === undefined || Number.isNaN(v)) ? "–" : Number(v).toFixed(n);
  function setText(id, text, cls) {
    const el = $(id);
    if (el.textContent !== text) el.textContent = text;
    const c = "v" + (cls ? " " + cls : "");
    if (el.className !== c) el.className = c;
  }

  function computeAlerts() {
    const out = [];
    if (!connected) out.push(["bad", "DASHBOARD DISCONNECTED"]);
    if (!selected) { out.push(["info", "waiting for a vehicle…"]); return out; }
    if (!live.includes(selected)) out.push(["bad", "VEHICLE " + selected + " OFFLINE"]);
    const st = latest.status, en = latest.energy, ro = latest.rotors;
    if (st && st.failsafe) out.push(["bad", "FAILSAFE"]);
    const ageLocal = lastStateArrival ? performance.now() - lastStateArrival : null;
    if (ageLocal === null) {
      out.push(["warn", "STALE STATE: no state received"]);
    } else if (ageLocal > STALE_MS) {
      out.push(["bad", "STALE STATE: no state for " + (ageLocal / 1000).toFixed(1) + " s"]);
    } else if (st && st.state_age_ms !== null && st.state_age_ms > STATE_AGE_MS) {
      out.push(["bad", "STALE STATE: state age " + st.state_age_ms.toFixed(0) + " ms"]);
    }
    if (en && en.tank_J !== null && en.tank_min_J !== null && en.tank_max_J !== null) {
      const span = en.tank_max_J - en.tank_min_J;
      if (en.tank_J <= en.tank_min_J + TANK_LOW_FRAC * span) {
        out.push(["bad", "TANK NEAR E⁻: " + fmt(en.tank_J - en.tank_min_J) + " J above E⁻"]);
      }
    }
    if (en && en.excess_J !== null && en.excess_J > EXCESS_WARN_J) {
      out.push(["warn", "NOT PASSIVE: energy excess +" + fmt(en.excess_J, 3) + " J"]);
    }
    if (ro && ro.saturated) {
      const ids = [];
      for (let i = 0; i < 6; i++) if (ro.saturated & (1 << i)) ids.push(i + 1);
      out.push(["bad", "ROTOR SATURATION: rotor" + (ids.length > 1 ? "s " : " ") + ids.join(", ")]);
    }
    return out;
  }

  let alertsKey = "";
  function renderAlerts() {
    const al = computeAlerts();
    stats.alerts = al.map((a) => a[1]);
    const key = JSON.stringify(al);
    if (key === alertsKey) return;
    alertsKey = key;
    const box = $("alerts");
    box.innerHTML = "";
    for (const [cls, text] of al) {
      const d = document.createElement("div");
      d.className = "alert" + (cls === "bad" ? "" : " " + cls);
      d.textContent = text;
      box.appendChild(d);
    }
  }

  function renderStatus() {
    const st = latest.status, en = latest.energy, fo = latest.force, s = latest.state;
    const pill = $("conn");
    const pc = connected ? "pill pill-on" : "pill pill-bad";
    if (pill.className !== pc) pill.className = pc;
    const pt = connected ? "live" : "disconnected";
    if (pill.textContent !== pt) pill.textContent = pt;
    setText("st-vehicle", selected || "–");
    if (st) {
      setText("st-mode", st.mode || "–");
      setText("st-armed", st.armed ? "ARMED" : "disarmed", st.armed ? "bad" : "");
      setText("st-phase", st.phase || "–");
      setText("st-failsafe", st.failsafe ? "FAILSAFE" : "no", st.failsafe ? "bad" : "good");
      setText("st-rate", fmt(st.state_rate_hz, 0) + " Hz");
      setText("st-latency", fmt(st.latency_ms, 1) + " ms");
      setText("st-age", fmt(st.state_age_ms, 0) + " ms",
              st.state_age_ms !== null && st.state_age_ms > STATE_AGE_MS ? "bad" : "");
      setText("st-drops", st.drops + " / " + st.bad_packets, st.bad_packets ? "bad" : "");
    }
    if (s) {
      setText("st-t", fmt(s.t, 2) + " s");
      setText("st-pos", s.pos.map((v) => fmt(v, 2)).join(" / ") + " m");
      setText("st-vel", s.vel.map((v) => fmt(v, 2)).join(" / ") + " m/s");
    }
    if (en) {
      setText("st-tank", fmt(en.tank_J, 2) + " J [" + fmt(en.tank_min_J, 1) + ", " + fmt(en.tank_max_J, 1) + "]");
      setText("st-ab", en.alpha + " / " + en.beta);
    }
    if (fo) {
      setText("st-force", fmt(fo.f_cmd) + " / " + fmt(fo.f_est) + " N");
      setText("st-tracking", fo.tracking_on ? "on" : "off", fo.tracking_on ? "good" : "");
    }
    stats.lagMs = median(drawnLagRing);
    stats.e2eMs = median(e2eRing);
    $("dbg-samples").textContent = stats.samples;
    $("dbg-draws").textContent = stats.draws;
    $("dbg-lag").textContent = stats.lagMs === null ? "–" : stats.lagMs.toFixed(0);
    $("dbg-e2e").textContent = stats.e2eMs === null ? "–" : stats.e2eMs.toFixed(0);
  }

  let lastFrame = -Infinity;
  function frame(ts) {
    requestAnimationFrame(frame);
    if (ts - lastFrame < FRAME_MS - 1) return;
    lastFrame = ts;
    drawPlots();
    renderStatus();
    renderAlerts();
  }

  if (!BENCH) $("bench-only").hidden = true;
  initPlots();
  renderSelector();
  connect();
  requestAnimationFrame(frame);
})();
