// intentd monitor: a WebSocket of JSON views, drawn into the page. No library, nothing fetched
// besides this page's own three files and its WebSocket.
"use strict";
(function () {
  const streams = new Map(); // name -> {el, trace: [[i, t, p_right, p_rest, label, reason]], events: [], lastI}
  let history = 30, lastCursor = 0;
  const $ = (sel, root) => (root || document).querySelector(sel);

  function text(el, s) { if (el.textContent !== s) el.textContent = s; }
  function cls(el, c) { if (el.className !== c) el.className = c; }
  function fmt(x, d) { return x === null || x === undefined ? "-" : Number(x).toFixed(d); }

  function connect() {
    const ws = new WebSocket((location.protocol === "https:" ? "wss://" : "ws://") + location.host + "/ws");
    ws.onopen = () => { text($("#conn"), "live"); cls($("#conn"), "good"); };
    ws.onclose = () => { text($("#conn"), "reconnecting"); cls($("#conn"), "bad"); setTimeout(connect, 1000); };
    ws.onmessage = (ev) => update(JSON.parse(ev.data));
  }

  function view(name) {
    let s = streams.get(name);
    if (!s) {
      const el = $("#stream-template").content.firstElementChild.cloneNode(true);
      el.dataset.stream = name;
      text($(".name", el), name);
      $("#streams").appendChild(el);
      s = {el: el, trace: [], events: [], lastI: 0, channels: ""};
      streams.set(name, s);
    }
    return s;
  }

  function update(msg) {
    history = msg.history_s;
    if (msg.full) { for (const s of streams.values()) { s.trace = []; s.events = []; s.lastI = 0; } }
    lastCursor = msg.cursor;
    for (const [name, st] of Object.entries(msg.streams)) {
      const s = view(name);
      for (const p of st.trace) if (p[0] > s.lastI) s.trace.push(p);
      for (const e of st.events) if (e.i > s.lastI) s.events.push(e);
      s.lastI = Math.max(s.lastI, ...st.trace.map((p) => p[0]), ...st.events.map((e) => e.i));
      const newest = s.trace.length ? s.trace[s.trace.length - 1][1] : 0;
      s.trace = s.trace.filter((p) => p[1] >= newest - history);
      if (s.events.length > 200) s.events = s.events.slice(-200);
      drawStream(s, st, msg);
    }
    for (const [name, s] of streams) if (!(name in msg.streams)) { s.el.remove(); streams.delete(name); }
    $("#no-streams").style.display = streams.size ? "none" : "";
    drawSide(msg);
  }

  function drawStream(s, st, msg) {
    const el = s.el;
    const served = st.served_by;
    const sb = $(".served-by", el);
    text(sb, served.length ? "served by " + served.join(", ") : "no daemon");
    cls(sb, "served-by " + (served.length === 1 ? "good" : "bad"));
    el.dataset.servedBy = served.join(",");
    const status = st.status || {};
    text($(".model", el), status.model_id ? status.model_id.slice(0, 19) : "");
    const lat = status.latency_ms || {};
    const dropped = Object.entries(status.samples_dropped || {}).map(([k, v]) => k + " " + v).join(", ") || "0";
    const stale = st.eeg.stale ? " | EEG stale" : "";
    text($(".counters", el), "state " + (status.state || "-") + stale + " | in " + (status.samples_in || 0) +
      " | dropped " + dropped + " | late " + (status.directives_late || 0) + " | gaps " + (status.gaps || 0) +
      " (monitor: " + st.eeg.gaps + ") | latency p50 " + fmt(lat.p50, 1) + " ms, p99 " + fmt(lat.p99, 1) + " ms" +
      (status.last_rejection ? " | " + status.last_rejection : ""));
    drawCalibration($(".calibration", el), st.calibration);
    drawGrid(s, st);
    const d = st.decision;
    const dec = $(".decision", el);
    text(dec, d ? d.label + " (" + d.reason + ") p(right) " + fmt(d.p_right, 2) + " p(rest) " + fmt(d.p_rest, 2) +
      " votes " + d.votes_left + "/" + d.votes_right : "no decision yet");
    text($(".reasons", el), "last " + history + " s: " +
      Object.entries(st.reasons).map(([k, v]) => k + " " + v).join(", "));
    drawTrace(s);
    drawEvents(s);
  }

  function drawCalibration(el, c) {
    if (!c) { text(el, ""); return; }
    let line = "calibration: " + c.state + " " + c.trials_done + "/" + c.trials + " trials";
    if (c.state === "done") {
      const e = c.expected, st = c.settings;
      line += " | CV accuracy " + fmt(c.cv_accuracy, 2) + " | expected cued " + fmt(e.cued_directive_accuracy, 2) +
        ", self-paced " + fmt(e.self_paced_directive_accuracy, 2) + " at " +
        fmt(e.self_paced_false_directives_per_min, 2) + " false/min | " + st.channels + ", " + st.window +
        " samples, " + (st.band || []).join("-") + " Hz | model " + c.model_id.slice(0, 19);
    } else if (c.state === "failed") {
      line += " | " + (c.error || "");
    }
    text(el, line);
    cls(el, "calibration " + (c.state === "failed" ? "bad" : c.state === "done" ? "good" : "warn"));
  }

  function drawGrid(s, st) {
    const grid = $(".grid", s.el);
    const channels = st.info ? st.info.channels : [];
    const key = channels.join(",");
    if (key !== s.channels) {
      grid.textContent = "";
      for (const c of channels) {
        const cell = document.createElement("div");
        cell.className = "chan unknown";
        cell.dataset.channel = c;
        cell.textContent = c;
        grid.appendChild(cell);
      }
      s.channels = key;
    }
    const q = st.quality;
    const cells = grid.children;
    for (let k = 0; k < cells.length; k++) {
      const state = q ? q.states[k] : "unknown";
      cells[k].dataset.state = state;
      cls(cells[k], "chan " + (!q ? "unknown" : state === "ok" ? "good" : "bad"));
      cells[k].title = channels[k] + ": " + state + (q ? " (sd " + fmt(q.std_uv[k], 1) + " uV, line " +
        fmt(q.line_ratio[k], 2) + ")" : "");
    }
    text($(".quality-summary", s.el), q ? (q.bad ? q.bad + " bad of " + channels.length : "all good") :
      "waiting for " + "EEG");
  }

  function drawTrace(s) {
    const cv = $(".trace", s.el);
    const w = cv.clientWidth || cv.width;
    if (cv.width !== w) cv.width = w;
    const h = cv.height, g = cv.getContext("2d");
    g.clearRect(0, 0, w, h);
    const tr = s.trace;
    const t1 = tr.length ? tr[tr.length - 1][1] : 0, t0 = t1 - history;
    const x = (t) => (t - t0) / history * w, y = (p) => h - 8 - p * (h - 16);
    for (const e of s.events) {
      if (e.kind !== "cue" || e.t < t0 - 10) continue;
      if (e.label === "left" || e.label === "right") {
        g.fillStyle = e.label === "left" ? "rgba(26,115,232,0.15)" : "rgba(217,48,37,0.15)";
        g.fillRect(x(e.t), 0, Math.max(2, (e.duration || 4) / history * w), h);
      } else if (e.label === "go") {
        g.fillStyle = "#777"; g.fillRect(x(e.t), 0, 1, h);
      }
    }
    g.strokeStyle = "#ddd"; g.beginPath(); g.moveTo(0, y(0.5)); g.lineTo(w, y(0.5)); g.stroke();
    for (const [col, k] of [["#8d6e00", 3], ["#111", 2]]) {
      g.strokeStyle = col; g.lineWidth = 1.3; g.beginPath();
      let pen = false;
      for (const p of tr) {
        if (p[k] === null) { pen = false; continue; }
        if (pen) g.lineTo(x(p[1]), y(p[k])); else g.moveTo(x(p[1]), y(p[k]));
        pen = true;
      }
      g.stroke();
    }
    for (const e of s.events) {
      if (e.kind !== "directive" || e.t < t0) continue;
      g.fillStyle = "#7b1fa2";
      const yy = e.side === "right" ? 10 : e.side === "left" ? h - 10 : h / 2;
      g.beginPath(); g.arc(x(e.t), yy, 5, 0, 2 * Math.PI); g.fill();
    }
    const last = tr.length ? tr[tr.length - 1] : null;
    cv.dataset.points = String(tr.length);
    cv.dataset.pRight = last && last[2] !== null ? String(last[2]) : "";
  }

  function drawEvents(s) {
    const ul = $(".events", s.el);
    const shown = s.events.filter((e) => e.kind !== "cue" || e.label !== "rest").slice(-40).reverse();
    const key = shown.length ? shown[0].i + ":" + shown.length : "";
    if (ul.dataset.key === key) return;
    ul.dataset.key = key;
    ul.textContent = "";
    for (const e of shown) {
      const li = document.createElement("li");
      li.className = e.kind;
      const clock = new Date(e.t * 1000).toLocaleTimeString();
      if (e.kind === "directive") {
        li.textContent = clock + " DIRECTIVE " + e.side + (e.cue ? " for " + e.cue : "") + " p " +
          fmt(e.probability, 2) + " latency " + fmt(e.latency_ms, 0) + " ms" +
          (e.answer_s !== null ? " (" + fmt(e.answer_s, 2) + " s after the cue)" : "") + " id " + e.id.slice(0, 8);
        li.dataset.side = e.side;
      } else if (e.kind === "cue") {
        li.textContent = clock + " cue " + e.label;
      } else {
        li.textContent = clock + " " + (e.daemons.length ? "served by " + e.daemons.join(", ") : "no daemon");
      }
      ul.appendChild(li);
    }
  }

  function drawSide(msg) {
    const r = msg.robot;
    text($("#robot-phase"), r ? r.task : "-");
    text($("#robot-side"), r && r.target ? r.target : "-");
    const safety = $("#robot-safety");
    const estop = msg.estop && msg.estop.engage;
    const state = !r ? "no robot" : r.stale ? "stale (no state for " + fmt(r.age_s, 1) + " s)" :
      r.stopped ? "stopped: " + (r.reason || "") : "ok";
    text(safety, state + (estop ? " | e-stop engaged" : ""));
    cls(safety, state === "ok" && !estop ? "good" : "bad");
    const fl = $("#fetches");
    const fkey = msg.fetches.map((f) => f.n + f.outcome).join();
    if (fl.dataset.key !== fkey) {
      fl.dataset.key = fkey;
      fl.textContent = "";
      for (const f of msg.fetches.slice().reverse()) {
        const li = document.createElement("li");
        li.value = f.n;
        li.textContent = f.side + ": " + f.outcome;
        li.className = f.outcome === "delivered" ? "good" : f.outcome === "running" ? "" : "bad";
        fl.appendChild(li);
      }
    }
    const dl = $("#daemons");
    dl.textContent = "";
    for (const [id, d] of Object.entries(msg.daemons)) {
      const li = document.createElement("li");
      li.className = d.alive ? "good" : "bad";
      li.dataset.daemon = id;
      li.textContent = id + (d.alive ? " serves " + (d.streams.join(", ") || "nothing") + " (sees " +
        d.members.length + ")" : " gone");
      dl.appendChild(li);
    }
    const c = msg.counters;
    const bad = Object.entries(c.malformed).map(([k, v]) => k + " " + v).join(", ");
    const drop = Object.entries(c.dropped).map(([k, v]) => k + " " + v).join(", ");
    text($("#counters"), (bad ? "malformed: " + bad + "  " : "") + (drop ? "dropped: " + drop + "  " : "") +
      (c.refused_streams ? "streams refused: " + c.refused_streams : ""));
  }

  connect();
})();
