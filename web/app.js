/* groundstation dashboard.
 *
 * Reads: WS /ws (JSON frames: {type:"frame", seq, t, state: <GET /api/state>, series}) with a
 * stale-detect watchdog and reconnect backoff. Writes: the HTTP API only (the same one scripts
 * use); every answer is shown to the operator. The token (when the server is not on loopback)
 * lives in sessionStorage and is sent as "Authorization: Bearer" on HTTP and as the
 * "bearer.TOKEN" subprotocol (or ?token= when it has characters a subprotocol cannot carry).
 */
"use strict";

const GS = (() => {
  const $ = (id) => document.getElementById(id);
  const TOKEN_KEY = "groundstation.token";
  const STALE_MS = 3000;          // no frame for this long: the link to the ground station is stale
  const WINDOW_S = 30;            // plot history
  const PLOT_HZ = 10;             // plots redraw at this rate (frames arrive at 20-30 Hz)
  const PLOT_H = 150;
  // The link names/labels and the LiCAS joint limits per arm come from the server (GET /api/meta).
  let LINKS = [];
  let JOINT_LIMITS_DEG = null;
  const DEG = 180 / Math.PI;

  const st = {
    token: sessionStorage.getItem(TOKEN_KEY) || "",
    ws: null, wsGen: 0, backoffMs: 500, lastMsgAt: 0, lastFrameAt: 0, connectAt: 0, reconnectTimer: null, authFailed: false,
    readOnly: false, pollTimer: null, frames: 0, lastState: null, viserUrl: null,
    lastSeq: 0, fpsCount: 0, fpsAt: performance.now(), fps: 0,
    relayUrl: null, relayWarmTimer: null,
  };
  const metrics = { frames: 0, reconnects: 0, opened: 0, plotRedraws: 0, maxGapMs: 0, viaRelay: 0, relayFallbacks: 0 };

  // ------------------------------------------------------------------ helpers

  const fmt = (v, nd = 2) => (v === null || v === undefined || !Number.isFinite(v)) ? "-" : v.toFixed(nd);
  const fmtDeg = (v, nd = 1) => (v === null || v === undefined || !Number.isFinite(v)) ? "-" : (v * DEG).toFixed(nd);
  function setText(el, text) { if (el && el.textContent !== text) el.textContent = text; }
  function setClass(el, cls) { if (el && el.className !== cls) el.className = cls; }
  function isLoopbackHost(h) { return h === "localhost" || h === "::1" || h === "[::1]" || /^127\./.test(h); }

  // ------------------------------------------------------------------ commands (HTTP API)

  function logCommand(label, kind, text) {
    const li = document.createElement("li");
    const t = new Date().toLocaleTimeString();
    li.className = kind;
    li.textContent = `${t}  ${label}: ${text}`;
    const ul = $("cmdlog");
    ul.prepend(li);
    while (ul.children.length > 30) ul.lastChild.remove();
  }

  let toastTimer = null;
  function toast(kind, text) {
    const el = $("toast");
    el.textContent = text;
    el.className = `toast ${kind}`;
    clearTimeout(toastTimer);
    toastTimer = setTimeout(() => el.classList.add("hidden"), kind === "ok" ? 2500 : 6000);
  }

  function describe(status, body) {
    let detail = "";
    if (body && typeof body === "object") {
      if (typeof body.detail === "string") detail = body.detail;
      else if (Array.isArray(body.detail)) detail = body.detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
      if (body.id && !detail.includes(body.id)) detail += ` (id ${body.id})`;
    }
    const names = { 200: "accepted", 201: "accepted", 202: "accepted", 401: "token required", 404: "no such command on this ground station",
                    409: "refused", 422: "invalid", 503: "unavailable", 504: "timeout" };
    return `${status} ${names[status] || ""}${detail ? " — " + detail : ""}`;
  }

  /** POST JSON; {status, body}, or null when nothing answered within `timeoutMs`. */
  async function post(url, body, timeoutMs) {
    const headers = { "Accept": "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    if (st.token) headers["Authorization"] = `Bearer ${st.token}`;
    try {
      const ctl = new AbortController();
      const timer = setTimeout(() => ctl.abort(), timeoutMs);
      const r = await fetch(url, { method: "POST", headers, body: body === undefined ? undefined : JSON.stringify(body), signal: ctl.signal });
      clearTimeout(timer);
      let data = null;
      try { data = await r.json(); } catch (_) { data = null; }
      return { status: r.status, body: data };
    } catch (e) {
      return null;
    }
  }

  /** The teleop relay's own command port (docs/teleop.md "The command port"): e-stop, enable
   * and disable go straight to the relay process, not through the API's; the API is the fallback. */
  function setRelayCommands(url) {
    if (!url || location.protocol === "https:") { st.relayUrl = null; return; }  // mixed content: the API only
    let port;
    try { port = new URL(url).port; } catch (_) { return; }
    const host = location.hostname.includes(":") ? `[${location.hostname}]` : location.hostname;
    const next = `http://${host}:${port}/api/teleop/command`;
    if (next === st.relayUrl) return;
    st.relayUrl = next;
    clearInterval(st.relayWarmTimer);
    const warm = () => { if (st.relayUrl) post(st.relayUrl, { op: "ping" }, 3000); };  // CORS preflight cached
    warm();
    st.relayWarmTimer = setInterval(warm, 60000);
  }

  /** POST a command; show the answer. Returns {status, body} (status 0: no answer).
   * `opts.relay`: the relay command port's op, tried first (1.5 s), then `path` on the API. */
  async function command(label, path, body, opts = {}) {
    let r = null;
    if (opts.relay && st.relayUrl) {
      r = await post(st.relayUrl, { op: opts.relay, ...(body || {}) }, 1500);
      if (r === null || r.status === 503) { metrics.relayFallbacks++; r = null; } else metrics.viaRelay++;
    }
    if (r === null) r = await post(path, body, 8000);
    if (r === null) {
      logCommand(label, "error", "no answer from the ground station");
      if (!opts.quiet) toast("error", `${label}: no answer from the ground station`);
      return { status: 0, body: null };
    }
    const status = r.status, data = r.body;
    const kind = status >= 200 && status < 300 ? "ok" : (status === 409 ? "refused" : "error");
    const text = describe(status, data);
    if (!(opts.quiet && kind === "ok")) {
      logCommand(label, kind, text);
      toast(kind, `${label}: ${text}`);
    }
    if (status === 401) askToken("The ground station refused the command: a valid token is required.");
    return { status, body: data };
  }

  // ------------------------------------------------------------------ token

  function askToken(why) {
    if (st.readOnly && !why) return;
    $("token-error").textContent = why || "";
    $("token-error").classList.toggle("hidden", !why);
    $("token-dialog").classList.remove("hidden");
    $("token-input").value = "";
    $("token-input").focus();
  }

  function setupToken() {
    $("token-form").addEventListener("submit", (ev) => {
      ev.preventDefault();
      st.token = $("token-input").value.trim();
      if (st.token) sessionStorage.setItem(TOKEN_KEY, st.token); else sessionStorage.removeItem(TOKEN_KEY);
      $("token-dialog").classList.add("hidden");
      stopReadOnly();
      st.authFailed = false;
      connect(true);
    });
    $("token-readonly").addEventListener("click", () => {
      $("token-dialog").classList.add("hidden");
      startReadOnly();
    });
  }

  // Observers without a token watch GET /api/state, polled at 2 Hz, where the server lets them
  // (a ground station with a token answers 401 to it too: docs/security.md).
  function startReadOnly() {
    st.readOnly = true;
    clearInterval(st.pollTimer);
    const poll = async () => {
      try {
        const r = await fetch("/api/state", { headers: { "Accept": "application/json" } });
        if (r.status === 401) { stopReadOnly(); askToken("This ground station shows its state only with the token."); return; }
        if (r.ok) {
          const s = await r.json();
          render(s);
          plots.push(seriesFromState(s), s);
          st.lastMsgAt = performance.now();
        }
      } catch (_) { /* the stale banner says it */ }
    };
    poll();
    st.pollTimer = setInterval(poll, 500);
    setConn("ro", "read-only (no token)");
  }
  function stopReadOnly() { st.readOnly = false; clearInterval(st.pollTimer); st.pollTimer = null; }

  // ------------------------------------------------------------------ WebSocket

  function setConn(kind, text) { setClass($("conn"), `conn ${kind}`); setText($("conn"), text); }

  function wsUrl() {
    const proto = location.protocol === "https:" ? "wss:" : "ws:";
    let url = `${proto}//${location.host}/ws`;
    const protocols = ["groundstation.v1"];
    if (st.token) {
      // A subprotocol must be an HTTP token; anything else goes in the query string.
      if (/^[A-Za-z0-9!#$%&'*+.^_`|~-]+$/.test(st.token)) protocols.push(`bearer.${st.token}`);
      else url += `?token=${encodeURIComponent(st.token)}`;
    }
    return { url, protocols };
  }

  function dropSocket() {
    const ws = st.ws;
    st.ws = null;
    if (ws) {
      ws.onopen = ws.onmessage = ws.onclose = ws.onerror = null;  // an old socket never touches the page again
      try { ws.close(1000, "reconnecting"); } catch (_) { /* already closed */ }
    }
  }

  function scheduleReconnect() {
    clearTimeout(st.reconnectTimer);
    const delay = st.backoffMs * (0.75 + Math.random() * 0.5);
    st.backoffMs = Math.min(st.backoffMs * 2, 3000);
    st.reconnectTimer = setTimeout(() => connect(false), delay);
  }

  function connect(immediate) {
    clearTimeout(st.reconnectTimer);
    if (st.readOnly) return;
    if (immediate) st.backoffMs = 500;
    dropSocket();
    const gen = ++st.wsGen;
    const { url, protocols } = wsUrl();
    let ws;
    try { ws = new WebSocket(url, protocols); } catch (e) { scheduleReconnect(); return; }
    st.ws = ws;
    metrics.opened++;
    st.connectAt = performance.now();  // the watchdog bounds a connect that hangs
    setConn("bad", "connecting");
    ws.onmessage = (ev) => {
      if (gen !== st.wsGen) return;
      const now = performance.now();
      if (metrics.frames) metrics.maxGapMs = Math.max(metrics.maxGapMs, now - st.lastMsgAt);
      st.lastMsgAt = now;
      let msg;
      try { msg = JSON.parse(ev.data); } catch (_) { return; }
      if (msg.type === "hello") {
        setText($("vehicle-id"), msg.vehicle_id || "");
        if (msg.urls) { setViser(msg.urls.viser); setRelayCommands(msg.urls.teleop_commands); }
        return;
      }
      if (msg.type !== "frame") return;
      st.lastFrameAt = now;
      st.backoffMs = 500;
      metrics.frames++;
      st.fpsCount++;
      st.lastSeq = msg.seq;
      render(msg.state);
      plots.push(msg.series || {}, msg.state);
    };
    ws.onclose = (ev) => {
      if (gen !== st.wsGen) return;
      st.ws = null;
      if (ev.code === 4401 || ev.code === 1008 && /token/.test(ev.reason || "")) {
        st.authFailed = true;
        setConn("bad", "token required");
        askToken(st.token ? "The token was refused." : "");
        return;  // no retry loop: the operator answers the dialog (or watches read-only)
      }
      metrics.reconnects++;
      setConn("bad", "reconnecting");
      scheduleReconnect();
    };
    ws.onerror = () => { /* onclose follows */ };
  }

  // Stale detection: frames come at 20-30 Hz; silence means a dead network, a frozen server or a
  // laptop that slept. Close and reconnect; the banner says so at once (within 250 ms).
  let lastWatch = performance.now();
  const pageStart = performance.now();
  function watchdog() {
    const now = performance.now();
    if (now - lastWatch > 1500) {
      // The page itself was frozen (a laptop's sleep, a busy renderer): queued frames may still be
      // waiting to be delivered. Give the socket a short grace before calling it stale.
      st.lastMsgAt = Math.max(st.lastMsgAt, now - STALE_MS + 1500);
    }
    lastWatch = now;
    const silent = now - st.lastMsgAt;
    if (now - st.fpsAt >= 1000) { st.fps = st.fpsCount * 1000 / (now - st.fpsAt); st.fpsCount = 0; st.fpsAt = now; }
    const banner = $("banner");
    const ws = st.ws;
    const open = ws && ws.readyState === WebSocket.OPEN;
    const live = open && silent <= STALE_MS && st.lastFrameAt >= st.connectAt;
    if (st.readOnly) {
      banner.textContent = silent > STALE_MS ? `NO ANSWER from the ground station for ${(silent / 1000).toFixed(0)} s`
        : "READ-ONLY: watching without the token (2 Hz); commands need the token";
      banner.className = silent > STALE_MS ? "banner" : "banner warn";
      return;
    }
    if (st.authFailed) {
      banner.textContent = "Not connected: this ground station needs its access token";
      banner.className = "banner warn";
      return;
    }
    if (live) {
      st.saidNoTelemetry = false;
      banner.className = "banner hidden";
      document.body.classList.remove("stale");
      setConn("ok", `live ${st.fps.toFixed(0)} Hz`);
      return;
    }
    if (!st.lastFrameAt) {
      if (now - pageStart > 1000) { banner.textContent = "Connecting to the ground station…"; banner.className = "banner warn"; }
    } else {
      const lost = (now - st.lastFrameAt) / 1000;
      banner.textContent = `NO TELEMETRY for ${lost.toFixed(0)} s — the values shown are old; reconnecting to the ground station`;
      banner.className = "banner";
      document.body.classList.add("stale");
      markLinksUnknown();
      if (!st.saidNoTelemetry) { st.saidNoTelemetry = true; speech.noTelemetry(); }
    }
    if (open && silent > STALE_MS) { metrics.reconnects++; dropSocket(); scheduleReconnect(); }
    else if (ws && ws.readyState === WebSocket.CONNECTING && now - st.connectAt > 5000) { metrics.reconnects++; dropSocket(); scheduleReconnect(); }
  }

  // ------------------------------------------------------------------ rendering

  /** The URL to embed: viser bound beyond loopback is reached through the host this page came
   * from (its own URL names 127.0.0.1 for a wildcard bind, useless on another computer). */
  function viserUrlFor(url, info, pageHost = location.hostname) {
    const u = new URL(url);
    if (info && info.loopback_only === false && !isLoopbackHost(pageHost)) {
      u.hostname = pageHost;
      if (info.port) u.port = String(info.port);
    }
    return { href: u.href, loopbackOnly: info ? info.loopback_only !== false : isLoopbackHost(u.hostname) };
  }

  function setViser(rawUrl, info) {
    if (!rawUrl) return;
    // Behind a token, or seen from another computer, the view comes through this page's own
    // port (`/viser/`, the token checked there: docs/security.md), not viser's open one.
    if (info && info.proxy && (st.token || !isLoopbackHost(location.hostname))) {
      const proxied = new URL(info.proxy + (st.token ? `?token=${encodeURIComponent(st.token)}` : ""), location.href).href;
      if (proxied === st.viserUrl) return;
      st.viserUrl = proxied;
      $("viser-link").href = proxied;
      $("viser-note").classList.add("hidden");
      $("viser").classList.remove("hidden");
      $("viser").src = proxied;
      return;
    }
    if (!info && st.token) return;  // the first frame's view3d section says where the view is
    const { href: url, loopbackOnly } = viserUrlFor(rawUrl, info);
    if (url === st.viserUrl) return;
    st.viserUrl = url;
    const u = new URL(url);
    const note = $("viser-note");
    $("viser-link").href = url;
    if (loopbackOnly && isLoopbackHost(u.hostname) && !isLoopbackHost(location.hostname)) {
      note.textContent = `The 3D view listens on ${u.host} (loopback) on the ground station computer only: viser has no access control.`;
      note.classList.remove("hidden");
      $("viser").classList.add("hidden");
      return;
    }
    note.classList.add("hidden");
    $("viser").classList.remove("hidden");
    $("viser").src = url;
  }

  const linkEls = {};
  function buildLinks() {
    for (const [key, label] of LINKS) {
      const el = document.createElement("div");
      el.className = "link off";
      el.id = `link-${key}`;
      el.innerHTML = `<b>${label}</b><span></span>`;
      $("links").appendChild(el);
      linkEls[key] = el;
    }
  }
  function markLinksUnknown() {
    for (const [key] of LINKS) { setClass(linkEls[key], "link off"); setText(linkEls[key].lastChild, "?"); }
  }
  function renderLinks(links) {
    for (const [key] of LINKS) {
      const h = links[key];
      const el = linkEls[key];
      if (!h || h.detail === "not configured") { setClass(el, "link off"); setText(el.lastChild, "not used"); el.title = ""; continue; }
      const age = h.age_s === null ? "never" : `${h.age_s.toFixed(h.age_s < 10 ? 1 : 0)} s`;
      if (h.up) { setClass(el, "link up"); setText(el.lastChild, h.age_s !== null && h.age_s >= 0.5 ? `${age} · ${h.rate_hz.toFixed(0)} Hz` : `${h.rate_hz.toFixed(0)} Hz`); }
      else if (h.connecting) { setClass(el, "link connecting"); setText(el.lastChild, "connecting…"); }
      else if (h.rx === 0 && h.age_s === null) { setClass(el, "link never"); setText(el.lastChild, h.detail || "never heard"); }
      else { setClass(el, "link down"); setText(el.lastChild, `LOST ${age}${h.detail ? " · " + h.detail : ""}`); }
      el.title = `last message ${age} ago; ${h.rx} messages, ${h.rejected} rejected${h.detail ? "; " + h.detail : ""}`;
    }
  }

  function renderVsl(v) {
    const prog = v.progress;
    const sigma = v.sigma, target = v.sigma_target;
    let name = "-", cls = "";
    if (sigma !== null && sigma !== undefined) {
      const moving = v.moving || (prog && prog.moving);
      if (moving) { name = "TRANSITION"; cls = "transition"; }
      else if (sigma <= 0.1) { name = "FLEXIBLE"; cls = "flexible"; }
      else if (sigma >= 0.9) { name = "RIGID"; cls = "rigid"; }
      else { name = `σ ${sigma.toFixed(2)}`; cls = "transition"; }
    }
    const stEl = $("vsl-state");
    setText(stEl, name); setClass(stEl, cls);
    setText($("sigma-meas"), fmt(sigma)); setText($("sigma-target"), fmt(target));
    setText($("load"), fmt(v.load_n, 1));
    $("btn-flexible").classList.toggle("active", target !== null && target !== undefined && target <= 0.001);
    $("btn-rigid").classList.toggle("active", target !== null && target !== undefined && target >= 0.999);
    const node = $("vsl-node");
    if (prog) { setText(node, prog.node_online ? "node online" : "node OFFLINE"); setClass(node, prog.node_online ? "pill ok" : "pill bad"); }
    else if (sigma !== null && sigma !== undefined) { setText(node, "node"); setClass(node, "pill"); }
    else { setText(node, "no VSL data"); setClass(node, "pill warn"); }
    let pct = 0, text = "idle";
    if (prog) {
      pct = Math.max(0, Math.min(1, prog.progress || 0));
      if (prog.moving && pct >= 0.999) text = `settling at σ ${fmt(prog.sigma)}`;
      else if (prog.moving) text = `${(pct * 100).toFixed(0)} %  ·  ETA ${prog.eta_s === null ? "?" : prog.eta_s.toFixed(1) + " s"}  ·  ${fmt(prog.rate_per_s, 3)} /s`;
      else text = pct >= 0.999 ? `done · σ ${fmt(prog.sigma)}` : `stopped at ${(pct * 100).toFixed(0)} %`;
    }
    $("vsl-progress-bar").style.width = `${(pct * 100).toFixed(1)}%`;
    setText($("vsl-progress-text"), text);
    const fault = v.fault || (prog && prog.fault);
    setText($("vsl-fault"), fault ? `VSL fault: ${fault}` : "");
    $("vsl-fault").classList.toggle("hidden", !fault);
  }

  // Every mode of the vehicle's type (pymavlink's table, `mavlink.modes`), after the usual ones.
  function renderModes(modes) {
    if (!Array.isArray(modes) || modes.join() === st.modesSeen) return;
    st.modesSeen = modes.join();
    const sel = $("mode-select");
    const have = new Set([...sel.options].map((o) => o.value));
    for (const name of modes) if (!have.has(name)) sel.add(new Option(name));
  }

  function renderVehicle(veh, vsl) {
    setText($("mode"), veh.mode || (veh.connected ? "?" : "NO LINK"));
    // The mode select follows the aircraft's mode, unless the operator is choosing one.
    const sel = $("mode-select");
    if (veh.mode && veh.mode !== st.lastMode && document.activeElement !== sel) {
      st.lastMode = veh.mode;
      if (![...sel.options].some((o) => o.value === veh.mode)) sel.add(new Option(veh.mode));
      sel.value = veh.mode;
    }
    const a = $("armed");
    if (!veh.connected && !veh.mode) { setText(a, "-"); setClass(a, "armed"); }
    else { setText(a, veh.armed ? "ARMED" : "DISARMED"); setClass(a, veh.armed ? "armed on" : "armed off"); }
    const b = veh.battery;
    setText($("battery"), b ? `${fmt(b.remaining_pct, 0)} %  ·  ${fmt(b.voltage_v, 1)} V  ·  ${fmt(b.current_a, 1)} A` : "-");
    // The pilot's row (NED/FRD degrees, as QGroundControl shows them), from `vehicle.pilot`:
    // `vehicle.attitude` is FLU/ENU (docs/frames.md), for the 3D view and the plots.
    const pil = veh.pilot || {};
    setText($("att-roll"), fmt(pil.roll_deg, 1)); setText($("att-pitch"), fmt(pil.pitch_deg, 1));
    const hdg = Number.isFinite(pil.heading_deg) ? Math.round(pil.heading_deg) % 360 : null;
    setText($("att-heading"), hdg === null ? "-" : String(hdg).padStart(3, "0"));
    setText($("hud-alt"), fmt(pil.alt_rel_m, 1)); setText($("hud-groundspeed"), fmt(pil.groundspeed_mps, 1));
    setText($("hud-climb"), fmt(pil.climb_mps, 1));
    const p = veh.position || [];
    setText($("pos-x"), fmt(p[0])); setText($("pos-y"), fmt(p[1])); setText($("pos-z"), fmt(p[2]));
    const tp = (vsl.tip && vsl.tip.position) || [];
    setText($("tip-x"), fmt(tp[0])); setText($("tip-y"), fmt(tp[1])); setText($("tip-z"), fmt(tp[2]));
    const al = (vsl.tip && vsl.tip.alpha) || [];
    setText($("alpha-x"), fmtDeg(al[0])); setText($("alpha-y"), fmtDeg(al[1]));
    setText($("pos-source"), veh.position_source || "no position");
  }

  /** The active `teleop.relay_stalled` alarm (docs/teleop.md), or undefined. */
  function relayStalled(alarms) {
    return (alarms || []).find((a) => a.id === "teleop.relay_stalled" && a.active);
  }

  function renderTeleop(t, alarms) {
    const el = $("teleop-state");
    let s = t.state || "disabled";
    if (s === "aligning" && t.align_progress) s = `aligning ${(t.align_progress * 100).toFixed(0)} %`;
    const stalled = relayStalled(alarms);
    if (stalled) s = `relay stalled (last ${s})`;
    setText(el, s); setClass(el, `teleop-state ${stalled ? "estop" : (t.state || "disabled")}`);
    setText($("teleop-reason"), stalled ? stalled.text : (t.reason || (t.leader_source ? `leader ${t.leader_source}` : "")));
    const rows = $("joints").tBodies[0];
    if (!rows.children.length) {
      for (const arm of ["L", "R"]) for (let j = 1; j <= 4; j++) {
        const tr = document.createElement("tr");
        tr.innerHTML = `<td>${arm}${j}</td><td></td><td></td><td></td><td></td>`;
        rows.appendChild(tr);
      }
    }
    const ld = t.leader, rf = t.reference, fb = t.follower;
    for (let k = 0; k < 8; k++) {
      const arm = k < 4 ? "q_left" : "q_right", j = k % 4;
      const leader = ld ? ld[arm][j] : null, sent = rf ? rf[arm][j] : null, fol = fb ? fb[arm][j] : null;
      const cells = rows.children[k].children;
      setText(cells[1], fmtDeg(leader)); setText(cells[2], fmtDeg(sent)); setText(cells[3], fmtDeg(fol));
      // the follower's error against what was sent (not the leader: while the gate is shut the
      // follower rightly holds still, and that is no error)
      const err = (sent !== null && fol !== null) ? fol - sent : null;
      setText(cells[4], fmtDeg(err));
      setClass(cells[4], err !== null && Math.abs(err * DEG) > 10 ? "err" : "");
    }
  }

  let alarmKey = "";
  function renderAlarms(alarms) {
    const now = Date.now() / 1000;
    const unacked = alarms.filter((a) => !a.acked);
    const count = $("alarm-count");
    setText(count, `${unacked.length} new / ${alarms.length}`);
    setClass(count, unacked.some((a) => a.severity === "critical") ? "pill bad" : unacked.length ? "pill warn" : "pill");
    // The header chip: the most severe unacknowledged alarm, visible without scrolling.
    const chip = $("alarm-chip");
    const active = alarms.filter((a) => a.active);
    const top = active.find((a) => !a.acked) || active[0];  // alarms() lists critical first
    if (top) {
      setText(chip, `${active.length > 1 ? active.length + " alarms: " : ""}${top.text}`);
      setClass(chip, `alarm-chip ${top.severity}${top.acked ? " acked" : ""}`);
    } else if (unacked.length) {
      setText(chip, `${unacked.length} cleared alarm${unacked.length > 1 ? "s" : ""} to acknowledge`);
      setClass(chip, "alarm-chip cleared");
    } else { setText(chip, "no alarms"); setClass(chip, "alarm-chip none"); }
    // Rebuild the list only when its membership changes (a rebuilt Ack button under the mouse
    // would swallow the click); texts ("no data for 3.1 s") and ages are updated in place.
    const key = alarms.map((a) => `${a.id}|${a.severity}|${a.active}|${a.acked}`).join(";");
    const ul = $("alarms");
    if (key === alarmKey) {
      alarms.forEach((a, i) => {
        const li = ul.children[i];
        if (!li) return;
        setText(li.querySelector(".txt"), `${a.active ? "" : "(cleared) "}${a.text}`);
        setText(li.querySelector(".age"), `${Math.max(0, now - a.t).toFixed(0)} s`);
      });
      return;
    }
    alarmKey = key;
    ul.replaceChildren();
    if (!alarms.length) { const li = document.createElement("li"); li.className = "muted"; li.textContent = "none"; ul.appendChild(li); return; }
    for (const a of alarms) {
      const li = document.createElement("li");
      li.className = `${a.severity}${a.acked ? "" : " unacked"}${a.active ? "" : " cleared"}`;
      li.dataset.id = a.id;
      const txt = document.createElement("span");
      txt.className = "txt";
      txt.textContent = `${a.active ? "" : "(cleared) "}${a.text}`;
      txt.title = `${a.id} from ${a.source}`;
      const age = document.createElement("span");
      age.className = "age"; age.dataset.t = a.t; age.textContent = `${Math.max(0, now - a.t).toFixed(0)} s`;
      li.append(txt, age);
      if (!a.acked) {
        const btn = document.createElement("button");
        btn.textContent = "Ack";
        btn.addEventListener("click", () => command(`ack ${a.id}`, "/api/alarms/ack", { id: a.id }));
        li.appendChild(btn);
      }
      ul.appendChild(li);
    }
  }

  // The autopilot's STATUSTEXTs (groundstation/vehicle/statuslog.py): NOTICE and INFO only here,
  // WARNING and worse here and in the alarm list; newest first, redrawn when a text arrives.
  let aplogSeq = -1;
  function renderAutopilotLog(lg) {
    if (!lg || !Array.isArray(lg.entries) || lg.seq === aplogSeq) return;
    aplogSeq = lg.seq;
    setText($("aplog-count"), String(lg.seq));
    const ul = $("aplog");
    ul.replaceChildren();
    if (!lg.entries.length) { const li = document.createElement("li"); li.className = "muted"; li.textContent = "none"; ul.appendChild(li); return; }
    for (const e of lg.entries.slice().reverse()) {
      const li = document.createElement("li");
      li.className = `sev-${e.level}`;
      const when = document.createElement("span");
      when.className = "age"; when.textContent = new Date(e.t * 1000).toLocaleTimeString();
      const lvl = document.createElement("span");
      lvl.className = "lvl"; lvl.textContent = e.level.toUpperCase();
      const txt = document.createElement("span");
      txt.className = "txt"; txt.textContent = e.text;
      li.append(when, lvl, txt);
      ul.appendChild(li);
    }
  }

  // ------------------------------------------------------------------ top bar: flight-critical status

  // The battery thresholds in effect and where each came from (groundstation/vehicle/battery.py):
  // the autopilot's BATT_* parameters, a [battery] setting, or the default until they are read.
  function batteryThresholds(bs) {
    if (!bs || !bs.thresholds) return "";
    const th = bs.thresholds, v = (t, unit) => (t && t.value !== null ? `${Number(t.value).toFixed(unit === "%" ? 0 : 2)} ${unit}` : "off");
    const line = (name, key, unit) => `${name} < ${v(th[key], unit)} (${th[key] ? th[key].source : "?"})`;
    return [`${bs.cells || "?"} cells (${bs.cells_source})`, `autopilot charge state ${bs.charge_state}`,
            line("warn", "warn_v", "V"), line("critical", "critical_v", "V"),
            line("warn", "warn_pct", "%"), line("critical", "critical_pct", "%")].join("\n");
  }

  const GPS_FIX = ["no GPS", "no fix", "2D", "3D", "DGPS", "RTK float", "RTK fixed", "static", "PPP"];
  function chip(id, text, cls, title) {
    const el = $(id);
    setText(el, text); setClass(el, `chip${cls ? " " + cls : ""}${id === "tb-mode" ? " mode-chip" : ""}`);
    if (title !== undefined && el.title !== title) el.title = title;
  }
  /** One chip per MAVLink link when there are several (/api/state mavlink.links): its rate, loss
   * by sequence and TIMESYNC round trip; the active one (commands go there) marked with a dot. */
  function renderMavlinkChips(links) {
    const box = $("tb-mavlinks");
    if (!box) return;
    if (!links || !links.length) { if (box.childElementCount) box.textContent = ""; return; }
    while (box.childElementCount < links.length) {
      const el = document.createElement("span");
      el.id = `tb-mavlink-${box.childElementCount}`;
      box.appendChild(el);
    }
    while (box.childElementCount > links.length) box.lastChild.remove();
    links.forEach((l, i) => {
      const name = `MAV${i + 1}${l.active ? " \u25CF" : ""}`;
      let text, cls;
      if (!l.live) {
        text = l.age_s === null ? `${name} never heard` : `${name} LOST ${l.age_s.toFixed(0)} s`;
        cls = l.age_s === null ? "warn" : "bad";
      } else {
        text = `${name} ${l.rate_hz.toFixed(0)} Hz ${l.loss_pct.toFixed(0)} %${l.rtt_ms !== null ? ` ${l.rtt_ms.toFixed(0)} ms` : ""}`;
        cls = l.loss_pct >= 10 ? "warn" : "ok";
      }
      chip(`tb-mavlink-${i}`, text, cls,
           `${l.url}${l.active ? " (active: commands go here)" : ""}: ${l.rate_hz} msg/s, ${l.lost} lost by sequence (${l.loss_pct} %), ` +
           `round trip ${l.rtt_ms === null ? "?" : l.rtt_ms + " ms"} (TIMESYNC), ${l.duplicates} copies dropped${l.mirrored ? ", mirrored" : ""}`);
    });
  }

  function renderTopBar(s) {
    const veh = s.vehicle || {};
    const connected = veh.connected;
    chip("tb-mode", veh.mode || (connected ? "?" : "NO LINK"), veh.mode ? "" : "bad");
    if (!veh.mode) chip("tb-armed", "-", "");
    else chip("tb-armed", veh.armed ? "ARMED" : "DISARMED", veh.armed ? "armed-on" : "armed-off");
    // battery: the ground station's own levels ([battery] thresholds), else the percentage alone
    const b = veh.battery, lvl = s.battery && s.battery.level;
    if (b) {
      const cells = s.battery && s.battery.cells;
      const cellV = cells && Number.isFinite(b.voltage_v) ? ` (${(b.voltage_v / cells).toFixed(2)})` : "";
      const text = `BAT ${fmt(b.remaining_pct, 0)} % ${fmt(b.voltage_v, 1)} V${cellV}`;
      const cls = lvl === "critical" ? "bad blink" : lvl === "warning" ? "warn" : lvl === "ok" ? "ok" : "info";
      chip("tb-battery", text, cls, `battery ${lvl || "?"}; ${fmt(b.current_a, 1)} A; ${batteryThresholds(s.battery)}`);
      const cell = $("battery");
      if (cell && s.battery) cell.title = `thresholds in effect:\n${batteryThresholds(s.battery)}`;
    } else chip("tb-battery", "BAT -", "");
    const g = veh.gps;
    if (g) {
      const fix = GPS_FIX[g.fix_type] || `fix ${g.fix_type}`;
      const sats = g.satellites === 255 ? "?" : g.satellites;
      const cls = g.fix_type >= 3 && (g.satellites === 255 || g.satellites >= 6) ? "ok" : g.fix_type >= 2 ? "warn" : "bad";
      chip("tb-gps", `GPS ${fix} ${sats} sat${g.hdop !== null ? " " + g.hdop.toFixed(1) : ""}`, cls,
           `GPS_RAW_INT: ${fix}, ${sats} satellites, HDOP ${g.hdop === null ? "?" : g.hdop.toFixed(2)}`);
    } else chip("tb-gps", "GPS -", "", "no GPS_RAW_INT from the autopilot");
    const e = veh.ekf, sens = veh.sensors;
    const bad = (sens && sens.unhealthy) || [];
    if (e || sens) {
      const vmax = e ? Math.max(e.velocity_variance, e.pos_horiz_variance, e.pos_vert_variance, e.compass_variance) : 0;
      let cls = "ok", text = "EKF ok";
      if (e && (!e.healthy || vmax >= 0.8)) { cls = "bad"; text = e.healthy ? `EKF var ${vmax.toFixed(2)}` : "EKF BAD"; }
      else if (e && vmax >= 0.5) { cls = "warn"; text = `EKF var ${vmax.toFixed(2)}`; }
      else if (!e) { cls = "info"; text = "EKF ?"; }
      if (bad.length) { cls = "bad"; text += ` · ${bad.join(", ")}`; }
      chip("tb-ekf", text, cls, `EKF_STATUS_REPORT${e ? ` flags 0x${e.flags.toString(16)}, variances vel ${fmt(e.velocity_variance)} pos ${fmt(e.pos_horiz_variance)} hgt ${fmt(e.pos_vert_variance)} mag ${fmt(e.compass_variance)}` : " not received"}; unhealthy sensors: ${bad.join(", ") || "none"}`);
    } else chip("tb-ekf", "EKF -", "", "no EKF_STATUS_REPORT / SYS_STATUS from the autopilot");
    const r = veh.radio;
    if (r && (r.age_s === null || r.age_s < 10)) {
      const pct = (v) => v === 255 ? null : Math.round(v / 2.54);
      const a = pct(r.rssi), bb = pct(r.remrssi);
      const worst = Math.min(a === null ? 100 : a, bb === null ? 100 : bb);
      chip("tb-radio", `radio ${a === null ? "?" : a}/${bb === null ? "?" : bb} %`, worst < 40 ? "bad" : worst < 60 ? "warn" : "ok",
           `RADIO_STATUS: RSSI ${r.rssi} here, ${r.remrssi} at the aircraft; noise ${r.noise}/${r.remnoise}; ${r.rxerrors} rx errors, ${r.fixed} fixed; tx buffer ${r.txbuf} %`);
    } else chip("tb-radio", "radio -", "", "no RADIO_STATUS (none from a UDP/Wi-Fi link)");
    renderMavlinkChips((s.mavlink && s.mavlink.links) || null);
    const t = s.teleop || {};
    const ts = t.state || "disabled";
    const tcls = { tracking: "ok", aligning: "warn", hold: "warn", estop: "bad", disabled: "" }[ts] ?? "info";
    let ttext = `teleop ${ts.toUpperCase()}`;
    if (ts === "aligning" && t.align_progress) ttext += ` ${(t.align_progress * 100).toFixed(0)} %`;
    const stalled = relayStalled(s.alarms);  // the relay alive but silent: its state is not known
    if (stalled) ttext = `teleop RELAY STALLED (last ${ts})`;
    chip("tb-teleop", ttext, stalled ? "bad" : tcls, stalled ? stalled.text : (t.reason || "teleoperation"));
  }

  // ------------------------------------------------------------------ spoken alerts (Web Speech API)

  const SPEECH_KEY = "groundstation.speech";
  const speech = (() => {
    const log = [];  // what was said (tests and the operator's curiosity)
    let on = localStorage.getItem(SPEECH_KEY) !== "off";
    let prev = null;
    const recent = new Map();
    // Chrome speaks only after the page has had a click or a key press (its autoplay rule).
    const silentUntilClick = () => on && navigator.userActivation && !navigator.userActivation.hasBeenActive;
    function label() {
      const b = $("speech-toggle");
      setText(b, !on ? "voice off" : silentUntilClick() ? "voice: click once" : "voice on");
      b.title = silentUntilClick() ? "spoken alerts are on; the browser lets the page speak after one click or key press"
        : "spoken alerts on/off (remembered)";
    }
    function setOn(v) {
      on = !!v;
      localStorage.setItem(SPEECH_KEY, on ? "on" : "off");
      const b = $("speech-toggle");
      b.setAttribute("aria-pressed", on ? "true" : "false");
      label();
      if (!on && window.speechSynthesis) { try { window.speechSynthesis.cancel(); } catch (_) { /* no speech */ } }
    }
    function say(text, urgent = false) {
      const now = performance.now();
      if (recent.has(text) && now - recent.get(text) < 3000) return;  // the same words, just said
      recent.set(text, now);
      log.push(text);
      if (log.length > 200) log.shift();
      if (!on || !window.speechSynthesis || typeof SpeechSynthesisUtterance === "undefined") return;
      try {
        const u = new SpeechSynthesisUtterance(text);
        u.rate = 1.1; u.lang = "en-US";
        if (urgent) window.speechSynthesis.cancel();  // a stop or a critical alarm goes first
        window.speechSynthesis.speak(u);
      } catch (_) { /* the page keeps working without a voice */ }
    }
    // the labels come with GET /api/meta, after this module starts: look them up when spoken
    const labelOf = (k) => (LINKS.find(([n]) => n === k) || [k, k])[1];
    function sigmaName(v) {
      if (!v || v.sigma === null || v.sigma === undefined) return null;
      const moving = v.moving || (v.progress && v.progress.moving);
      if (moving) return "moving";
      return v.sigma >= 0.9 ? "rigid" : v.sigma <= 0.1 ? "flexible" : "between";
    }
    /** Compare this state with the previous one and say what changed. */
    function update(s) {
      if (on && $("speech-toggle").textContent !== "voice on") label();
      const veh = s.vehicle || {}, links = s.links || {};
      const cur = {
        mode: veh.mode || null, armed: !!veh.armed, hasVehicle: !!veh.mode,
        links: Object.fromEntries(LINKS.map(([k]) => {
          const h = links[k];
          const kind = !h || h.detail === "not configured" ? "off" : h.up ? "up" : h.connecting ? "connecting" : (h.rx === 0 && h.age_s === null ? "never" : "down");
          return [k, kind];
        })),
        battery: (s.battery && s.battery.level) || "unknown",
        pct: veh.battery ? veh.battery.remaining_pct : null,
        vsl: sigmaName(s.vsl), teleop: (s.teleop && s.teleop.state) || "disabled",
      };
      const p = prev;
      prev = cur;
      if (!p) return;  // the first frame: the state as it is, nothing has changed yet
      for (const [k] of LINKS) {
        if (p.links[k] === "up" && cur.links[k] === "down") say(`${labelOf(k)} link lost`, k === "mavlink");
        else if (p.links[k] === "down" && cur.links[k] === "up") say(`${labelOf(k)} link regained`);
      }
      if (cur.hasVehicle && p.hasVehicle && cur.mode !== p.mode) say(`mode ${String(cur.mode).toLowerCase().replace(/_/g, " ")}`);
      if (cur.hasVehicle && p.hasVehicle && cur.armed !== p.armed) say(cur.armed ? "armed" : "disarmed", !cur.armed);
      if (cur.battery !== p.battery && (cur.battery === "warning" || cur.battery === "critical")) {
        const pct = Number.isFinite(cur.pct) ? `, ${cur.pct.toFixed(0)} percent` : "";
        say(cur.battery === "critical" ? `battery critical${pct}, land now` : `battery low${pct}`, cur.battery === "critical");
      }
      if (p.vsl === "moving" && (cur.vsl === "rigid" || cur.vsl === "flexible")) say(cur.vsl);
      if (cur.teleop !== p.teleop) {
        if (cur.teleop === "hold") say("teleop hold");
        else if (cur.teleop === "estop") say("arms stopped, e-stop", true);
      }
    }
    function noTelemetry() { say("no telemetry from the ground station", true); }
    function setup() {
      setOn(on);
      $("speech-toggle").addEventListener("click", () => { setOn(!on); if (on) say("voice on"); });
    }
    return { setup, update, say, noTelemetry, log, get on() { return on; }, setOn };
  })();

  // ------------------------------------------------------------------ hold-to-confirm

  /** Buttons that act only after being held `data-hold-ms` (pointer or Enter): never window.confirm,
   * which browsers let users suppress (it then silently returns false). */
  const holdActions = {};
  function setupHoldConfirm() {
    let hint = null, hintTimer = null;
    function showHint(btn, text) {
      if (!hint) { hint = document.createElement("div"); hint.className = "hold-hint"; document.body.appendChild(hint); }
      const r = btn.getBoundingClientRect();
      hint.textContent = text;
      hint.style.left = `${Math.max(4, Math.min(window.innerWidth - 220, r.left))}px`;
      hint.style.top = `${r.bottom + 4}px`;
      hint.classList.remove("hidden");
      clearTimeout(hintTimer);
      hintTimer = setTimeout(() => hint.classList.add("hidden"), 1800);
    }
    for (const btn of document.querySelectorAll("button.hold-confirm")) {
      const ms = Number(btn.dataset.holdMs) || 1000;
      btn.style.setProperty("--hold-ms", `${ms}ms`);
      const fill = document.createElement("span"); fill.className = "hold-fill"; btn.appendChild(fill);
      let timer = null, startedAt = 0;
      const begin = () => {
        if (timer) return;
        startedAt = performance.now();
        btn.classList.remove("done");
        void btn.offsetWidth;  // restart the fill's transition
        btn.classList.add("holding");
        timer = setTimeout(() => {
          timer = null;
          btn.classList.remove("holding"); btn.classList.add("done");
          setTimeout(() => btn.classList.remove("done"), 600);
          metrics.holdActs = (metrics.holdActs || 0) + 1;
          const act = holdActions[btn.id];
          if (act) act();
        }, ms);
      };
      const cancel = (why) => {
        if (!timer) return;
        clearTimeout(timer); timer = null;
        btn.classList.remove("holding");
        metrics.holdCancels = (metrics.holdCancels || 0) + 1;
        if (why === "short") showHint(btn, `hold ${(ms / 1000).toFixed(1)} s to confirm: released after ${((performance.now() - startedAt) / 1000).toFixed(1)} s`);
      };
      btn.addEventListener("pointerdown", (ev) => { if (ev.button === 0) { ev.preventDefault(); btn.setPointerCapture?.(ev.pointerId); begin(); } });
      btn.addEventListener("pointerup", () => cancel("short"));
      btn.addEventListener("pointercancel", () => cancel("gone"));
      btn.addEventListener("lostpointercapture", () => cancel("gone"));
      btn.addEventListener("keydown", (ev) => { if (ev.key === "Enter") { ev.preventDefault(); ev.stopPropagation(); if (!ev.repeat) begin(); } });
      btn.addEventListener("keyup", (ev) => { if (ev.key === "Enter") cancel("short"); });
      btn.addEventListener("blur", () => cancel("gone"));
      btn.addEventListener("click", (ev) => ev.preventDefault());  // a click alone never acts
      btn.addEventListener("contextmenu", (ev) => ev.preventDefault());  // a long touch is a hold
    }
  }

  // ------------------------------------------------------------------ hands-free: pedal / gamepad

  const PAD_KEY = "groundstation.gamepad";
  const PAD_ACTIONS = ["flexible", "rigid", "estop"];
  const PAD_DEFAULTS = { enabled: true, map: { flexible: { button: 0 }, rigid: { button: 1 }, estop: { button: 2 } } };
  const pad = (() => {
    let cfg = load();
    let learning = null;  // the action whose binding the next press sets
    const before = new Map();  // "pad index:b3" / "a1+" -> pressed in the previous poll
    let connected = [];
    function load() {
      try {
        const c = JSON.parse(localStorage.getItem(PAD_KEY) || "null");
        if (c && typeof c === "object" && c.map) return { enabled: c.enabled !== false, map: c.map };
      } catch (_) { /* a broken entry: the defaults */ }
      return JSON.parse(JSON.stringify(PAD_DEFAULTS));
    }
    function save() { localStorage.setItem(PAD_KEY, JSON.stringify(cfg)); }
    const bindText = (b) => !b ? "-" : b.button !== undefined ? `button ${b.button + 1}` : `axis ${b.axis + 1}${b.dir > 0 ? "+" : "-"}`;
    const shortText = (b) => !b ? "" : b.button !== undefined ? `pad ${b.button + 1}` : `pad axis ${b.axis + 1}${b.dir > 0 ? "+" : "-"}`;
    function show() {
      for (const tr of document.querySelectorAll("#pad-map tr")) {
        const a = tr.dataset.action;
        setText(tr.querySelector(".pad-bind"), learning === a ? "press a pedal / button…" : bindText(cfg.map[a]));
        tr.classList.toggle("learning", learning === a);
      }
      const on = cfg.enabled;
      $("pad-enabled").checked = on;
      const keys = (base, a) => base + (on && cfg.map[a] ? ` · ${shortText(cfg.map[a])}` : "");
      setText($("keys-flexible"), keys("F", "flexible"));
      setText($("keys-rigid"), keys("R", "rigid"));
      setText($("estop-keys"), keys("Space / Esc", "estop"));
      setText($("pad-learning"), learning ? `learning ${learning.toUpperCase()}: press the pedal or button (Learn again cancels)` : "");
    }
    function inputs(gp) {
      // the pressed inputs of one gamepad: buttons, and axes pushed beyond 0.5 (analogue pedals)
      const out = [];
      (gp.buttons || []).forEach((b, i) => { if (b && (b.pressed || b.value > 0.5)) out.push({ button: i }); });
      (gp.axes || []).forEach((v, i) => { if (v > 0.5) out.push({ axis: i, dir: 1 }); else if (v < -0.5) out.push({ axis: i, dir: -1 }); });
      return out;
    }
    const keyOf = (gi, b) => b.button !== undefined ? `${gi}:b${b.button}` : `${gi}:a${b.axis}${b.dir > 0 ? "+" : "-"}`;
    const same = (x, y) => !!x && !!y && x.button === y.button && x.axis === y.axis && (x.axis === undefined || x.dir === y.dir);
    function poll() {
      let pads = [];
      try { pads = navigator.getGamepads ? Array.from(navigator.getGamepads() || []).filter(Boolean) : []; } catch (_) { pads = []; }
      const ids = pads.map((g) => g.id);
      if (ids.join("|") !== connected.join("|")) {
        connected = ids;
        const st = $("pad-status");
        setText(st, ids.length ? `${ids.length} pad${ids.length > 1 ? "s" : ""}` : "no pad");
        setClass(st, ids.length ? "pill ok" : "pill");
        st.title = ids.join("\n");
      }
      const now = new Set();
      pads.forEach((gp, gi) => {
        for (const b of inputs(gp)) {
          const k = keyOf(gp.index ?? gi, b);
          now.add(k);
          if (before.has(k)) continue;  // held, not a new press: no repeat
          if (learning) {
            cfg.map[learning] = b;
            for (const other of PAD_ACTIONS) if (other !== learning && same(cfg.map[other], b)) delete cfg.map[other];
            learning = null; save(); show();
            continue;
          }
          if (!cfg.enabled) continue;
          for (const a of PAD_ACTIONS) if (same(cfg.map[a], b)) { metrics.padActions = (metrics.padActions || 0) + 1; act(a); }
        }
      });
      before.clear();
      for (const k of now) before.set(k, true);
    }
    function act(a) {
      if (a === "estop") estop();
      else stiffness(a);
    }
    function setup() {
      for (const tr of document.querySelectorAll("#pad-map tr")) {
        const a = tr.dataset.action;
        tr.querySelector(".pad-learn").addEventListener("click", () => { learning = learning === a ? null : a; show(); });
        tr.querySelector(".pad-clear").addEventListener("click", () => { delete cfg.map[a]; if (learning === a) learning = null; save(); show(); });
      }
      $("pad-enabled").addEventListener("change", (ev) => { cfg.enabled = ev.target.checked; save(); show(); });
      $("pad-defaults").addEventListener("click", () => { cfg = JSON.parse(JSON.stringify(PAD_DEFAULTS)); learning = null; save(); show(); });
      show();
      setInterval(poll, 30);  // the Gamepad API has no events for buttons: poll (cheap)
    }
    return { setup, poll, get config() { return cfg; } };
  })();

  function renderRecorder(s) {
    const r = s.record;  // the recorder's section of /api/state
    const el = $("rec-state");
    if (!r || typeof r !== "object") { setText(el, "no recorder"); setClass(el, "pill"); return; }
    if (r.error) { setText(el, `error: ${r.error}`); setClass(el, "pill bad"); return; }
    if (r.recording) {
      const mb = (r.bytes || 0) / 1e6;
      setText(el, `REC ${(r.duration_s || 0).toFixed(0)} s · ${mb.toFixed(1)} MB${r.dropped ? ` · ${r.dropped} dropped` : ""}`);
      el.title = r.file || "";
      setClass(el, "pill bad");
    } else { setText(el, r.file ? "stopped" : "idle"); setClass(el, "pill"); }
  }

  function render(s) {
    if (!s) return;
    st.lastState = s;
    st.frames++;
    setText($("vehicle-id"), s.vehicle_id || "");
    if (s.urls) { setViser(s.urls.viser, s.view3d); setRelayCommands(s.urls.teleop_commands); }
    setText($("viser-status"), s.view3d && s.view3d.status ? s.view3d.status : "");
    if (s.urls && !s.urls.viser && st.viserUrl === null) {
      st.viserUrl = "";
      $("viser").classList.add("hidden");
      $("viser-note").textContent = "3D view not running on this ground station (groundstation.view3d).";
      $("viser-note").classList.remove("hidden");
    }
    renderLinks(s.links || {});
    renderTopBar(s);
    speech.update(s);
    renderVehicle(s.vehicle || {}, s.vsl || {});
    renderModes((s.mavlink || {}).modes);
    renderVsl(s.vsl || {});
    renderTeleop(s.teleop || {}, s.alarms);
    renderAlarms(s.alarms || []);
    renderAutopilotLog(s.autopilot_log);
    renderRecorder(s);
    renderScheduler(s.scheduler);
    renderReplay(s.replay);
  }

  // Automatic stiffness regulation (groundstation/scheduler.py): on/off, policy, its last switch
  // and why, and whether an operator command has suspended it.
  function renderScheduler(sc) {
    const card = $("sched-card");
    card.classList.toggle("hidden", !sc || typeof sc !== "object");
    if (!sc || typeof sc !== "object") return;
    const pill = $("sched-state");
    if (!sc.enabled) { setText(pill, "OFF (manual)"); setClass(pill, "pill"); }
    else if (sc.overridden) { setText(pill, "OVERRIDDEN"); setClass(pill, "pill warn"); }
    else if (sc.disturbed) { setText(pill, `AUTO · disturbed`); setClass(pill, "pill ok"); }
    else { setText(pill, `AUTO · ${sc.policy}`); setClass(pill, "pill ok"); }
    const btn = $("btn-sched-toggle");
    setText(btn, sc.enabled ? (sc.overridden ? "Resume auto" : "Disable auto") : "Enable auto");
    setClass(btn, sc.enabled && !sc.overridden ? "" : "go");
    const sel = $("sched-policy");
    if (document.activeElement !== sel && sel.value !== sc.policy) sel.value = sc.policy;
    const phase = sc.effective_phase || sc.phase;
    setText($("sched-phase"), `phase: ${phase || "none"}${sc.disturbed && sc.disturbed_reason ? ` · ${sc.disturbed_reason}` : ""}`);
    const ov = $("sched-override");
    if (sc.enabled && sc.overridden) {
      const left = sc.override_remaining_s;
      setText(ov, `Operator command overrides the scheduler ${left === null || left === undefined ? "until resumed" : `for ${left.toFixed(0)} s more`}`);
      ov.title = "Resume auto hands control back now";
      ov.classList.remove("hidden");
    } else ov.classList.add("hidden");
    const h = (sc.history || [])[sc.history ? sc.history.length - 1 : 0];
    if (h) {
      const ago = Math.max(0, Date.now() / 1000 - h.t);
      const res = h.result ? ` · ${h.result}` : " · sent";
      setText($("sched-last"), `last auto switch: ${String(h.mode).toUpperCase()} ${ago < 90 ? ago.toFixed(0) + " s" : (ago / 60).toFixed(0) + " min"} ago — ${h.reason}${res}`);
    } else setText($("sched-last"), "no automatic switch yet");
  }

  // Replay of a recorded log (groundstation replay FILE.mcap): play/pause, seek, speed.
  let replaySeeking = false;
  function renderReplay(r) {
    const bar = $("replay-bar");
    const on = !!r && typeof r === "object";
    bar.classList.toggle("hidden", !on);
    document.body.classList.toggle("replaying", on);
    st.replay = on ? r : null;
    if (!on) return;
    const name = String(r.file || "").split("/").pop();
    setText($("replay-file"), name); $("replay-file").title = r.file || "";
    const pill = $("replay-state");
    setText(pill, r.error ? `error: ${r.error}` : (r.state || "-"));
    setClass(pill, r.error || r.state === "failed" ? "pill bad" : r.state === "playing" ? "pill ok" : "pill warn");
    const btn = $("btn-replay-toggle");
    setText(btn, r.state === "playing" ? "Pause" : "Play");
    setClass(btn, r.state === "playing" ? "" : "go");
    const dur = Number(r.duration_s) || 0, t = Number(r.t_s) || 0;
    const seek = $("replay-seek");
    if (String(seek.max) !== String(dur)) seek.max = String(dur);
    if (!replaySeeking) seek.value = String(t);
    setText($("replay-time"), `${(replaySeeking ? Number(seek.value) : t).toFixed(1)} / ${dur.toFixed(1)} s`);
    const sp = $("replay-speed");
    if (document.activeElement !== sp && Number(sp.value) !== r.speed) {
      if (![...sp.options].some((o) => Number(o.value) === r.speed)) sp.add(new Option(`${r.speed}×`, String(r.speed)));
      sp.value = [...sp.options].find((o) => Number(o.value) === r.speed).value;
    }
  }

  // The plots' rows from one /api/state snapshot (read-only observers poll it at 2 Hz).
  function seriesFromState(s) {
    const t = s.t, out = { att: [], uav: [], tip: [], vsl: [] };
    const veh = s.vehicle || {}, v = s.vsl || {};
    const num = (x) => (typeof x === "number" && Number.isFinite(x)) ? x : null;
    if (!Number.isFinite(t)) return out;
    if (veh.attitude) out.att.push([t, num(veh.attitude.roll), num(veh.attitude.pitch), num(veh.attitude.yaw)]);
    if (Array.isArray(veh.position)) out.uav.push([t, num(veh.position[0]), num(veh.position[1]), num(veh.position[2])]);
    const tip = v.tip;
    if (tip && Array.isArray(tip.position)) {
      const a = tip.alpha || [];
      out.tip.push([t, num(tip.position[0]), num(tip.position[1]), num(tip.position[2]), num(a[0]), num(a[1])]);
    }
    if (num(v.sigma) !== null) out.vsl.push([t, num(v.sigma_target), num(v.sigma), num(v.load_n)]);
    return out;
  }

  // ------------------------------------------------------------------ plots (uPlot)

  const plots = (() => {
    const cols = (n) => Array.from({ length: n }, () => []);
    const data = { pos: cols(7), att: cols(6), sigma: cols(3), load: cols(2) };
    let uplots = {};
    let dirty = false;
    // Hold-merge of two time-sorted streams into rows aligned on their union of timestamps.

    function bandColor(sigma) {
      if (sigma <= 0.1) return "rgba(47,111,228,0.22)";
      if (sigma >= 0.9) return "rgba(217,54,54,0.22)";
      return "rgba(155,89,208,0.20)";
    }
    // Background bands as in the paper's plots: blue flexible, red rigid (purple in between).
    function drawBands(u) {
      const ts = data.sigma[0], ss = data.sigma[2];
      if (!ts.length) return;
      const ctx = u.ctx, top = u.bbox.top, h = u.bbox.height;
      ctx.save();
      // A sample without a measured sigma (null) keeps the band of the one before it.
      let start = 0, held = ss[0] ?? 0, c0 = bandColor(held);
      for (let i = 1; i <= ts.length; i++) {
        let c = c0;
        if (i < ts.length) {
          if (ss[i] !== null && ss[i] !== undefined) held = ss[i];
          c = bandColor(held);
          if (c === c0) continue;
        }
        const t1 = i < ts.length ? ts[i] : (u.scales.x.max ?? ts[ts.length - 1]);
        const x0 = Math.max(u.bbox.left, u.valToPos(ts[start], "x", true));
        const x1 = Math.min(u.bbox.left + u.bbox.width, u.valToPos(t1, "x", true));
        if (x1 > x0) { ctx.fillStyle = c0; ctx.fillRect(x0, top, x1 - x0, h); }
        start = i; c0 = c;
      }
      ctx.restore();
    }

    const axis = { stroke: "#aab3bf", grid: { stroke: "#2a313b", width: 1 }, ticks: { stroke: "#2a313b" } };
    const two = (n) => String(n).padStart(2, "0");
    const clock = (u, vals) => vals.map((v) => { const d = new Date(v * 1000); return `${two(d.getHours())}:${two(d.getMinutes())}:${two(d.getSeconds())}`; });
    function make(el, series, yLabel, range) {
      const width = Math.max(200, el.clientWidth);
      const opts = {
        width, height: PLOT_H, pxAlign: 0,
        cursor: { drag: { x: false, y: false } },
        scales: { x: { time: true }, y: range ? { range } : { auto: true } },
        axes: [{ ...axis, values: clock, space: 70 }, { ...axis, label: yLabel, size: 48 }],
        series: [{ label: "" }, ...series.map((x) => ({ spanGaps: true, ...x }))],
        legend: { live: false },
        hooks: { drawClear: [drawBands] },
      };
      return new uPlot(opts, [[]].concat(series.map(() => [])), el);
    }

    function init() {
      if (typeof uPlot === "undefined") { console.warn("uPlot missing"); return; }
      const c = { x: "#ff6b6b", y: "#4cd97b", z: "#5b9dff" };
      uplots.pos = make($("plot-pos"), [
        { label: "UAV x", stroke: c.x, width: 1.5 }, { label: "UAV y", stroke: c.y, width: 1.5 }, { label: "UAV z", stroke: c.z, width: 1.5 },
        { label: "tip x", stroke: c.x, dash: [5, 4], width: 1.5 }, { label: "tip y", stroke: c.y, dash: [5, 4], width: 1.5 }, { label: "tip z", stroke: c.z, dash: [5, 4], width: 1.5 },
      ], "m");
      uplots.att = make($("plot-att"), [
        { label: "roll", stroke: c.x, width: 1.5 }, { label: "pitch", stroke: c.y, width: 1.5 }, { label: "yaw", stroke: c.z, width: 1, show: false },
        { label: "α x", stroke: c.x, dash: [5, 4], width: 1.5 }, { label: "α y", stroke: c.y, dash: [5, 4], width: 1.5 },
      ], "deg");
      uplots.sigma = make($("plot-sigma"), [
        { label: "σ target", stroke: "#f0b429", width: 2, paths: uPlot.paths.stepped({ align: 1 }) },
        { label: "σ measured", stroke: "#e8ecf1", width: 1.5 },
      ], "σ", [-0.05, 1.05]);
      uplots.load = make($("plot-load"), [{ label: "load", stroke: "#4cd97b", width: 1.5 }], "N");
      window.addEventListener("resize", resize);
      setInterval(redraw, 1000 / PLOT_HZ);
    }

    function resize() {
      for (const [k, u] of Object.entries(uplots)) {
        const el = $(`plot-${k}`);
        u.setSize({ width: Math.max(200, el.clientWidth), height: PLOT_H });
      }
    }

    // Put one stream's values at time t: a row of its own (the other streams' columns null, drawn
    // across by spanGaps), or into the row that already has exactly that t. A stream that lags
    // (a stalled simulator, a slow link) lands in its place in time instead of being dropped.
    function insertAt(cols, t, offset, values) {
      const ts = cols[0];
      let i = ts.length;
      if (i && ts[i - 1] >= t) {  // late: binary search its place (rare, so the splice is fine)
        let lo = 0, hi = ts.length;
        while (lo < hi) { const mid = (lo + hi) >> 1; if (ts[mid] < t) lo = mid + 1; else hi = mid; }
        i = lo;
      }
      if (i < ts.length && ts[i] === t) {
        for (let k = 0; k < values.length; k++) cols[offset + k][i] = values[k];
        return;
      }
      for (let c = 0; c < cols.length; c++) {
        const v = c === 0 ? t : (c >= offset && c < offset + values.length ? values[c - offset] : null);
        if (i === ts.length) cols[c].push(v); else cols[c].splice(i, 0, v);
      }
    }

    function mergeInto(cols, streams) {
      // streams: [{rows, pick: row -> values}]; each stream owns the next columns in order.
      let offset = 1;
      for (const s of streams) {
        const width = s.width;
        for (const r of s.rows) if (r && Number.isFinite(r[0])) insertAt(cols, r[0], offset, s.pick(r));
        offset += width;
      }
    }

    function trim(cols, now) {
      const ts = cols[0];
      let n = 0;
      while (n < ts.length && ts[n] < now - WINDOW_S) n++;
      if (n) for (const c of cols) c.splice(0, n);
    }

    const deg = (v) => (v === null || v === undefined) ? null : v * DEG;

    // The plots' clock is the ground station's (state.t), or the log's in a replay, carried on by
    // the local monotonic clock between frames: the browser's own wall clock may be off.
    const pclock = { t: null, at: 0, rate: 1 };
    function clockNow() {
      return pclock.t === null ? Date.now() / 1000 : pclock.t + pclock.rate * (performance.now() - pclock.at) / 1000;
    }
    function clear() {
      for (const cols of Object.values(data)) for (const c of cols) c.length = 0;
    }

    function push(series, state) {
      const rep = state && state.replay;
      const t = rep && Number.isFinite(rep.t_unix) ? rep.t_unix : (state && Number.isFinite(state.t) ? state.t : null);
      if (t !== null) {
        // A seek backwards in a replay (or a restarted log): the old rows are of another time.
        if (rep && pclock.t !== null && t < clockNow() - 2.0) clear();
        pclock.t = t; pclock.at = performance.now();
        pclock.rate = rep ? (rep.state === "playing" ? (Number(rep.speed) || 1) : 0) : 1;
      }
      const now = clockNow();
      mergeInto(data.pos, [
        { rows: series.uav || [], width: 3, pick: (r) => [r[1], r[2], r[3]] },
        { rows: series.tip || [], width: 3, pick: (r) => [r[1], r[2], r[3]] },
      ]);
      mergeInto(data.att, [
        { rows: series.att || [], width: 3, pick: (r) => [deg(r[1]), deg(r[2]), deg(r[3])] },
        { rows: series.tip || [], width: 2, pick: (r) => [deg(r[4]), deg(r[5])] },
      ]);
      mergeInto(data.sigma, [{ rows: series.vsl || [], width: 2, pick: (r) => [r[1], r[2]] }]);
      mergeInto(data.load, [{ rows: series.vsl || [], width: 1, pick: (r) => [r[3]] }]);
      for (const cols of Object.values(data)) trim(cols, now);
      dirty = true;
    }

    function redraw() {
      // Read-only observers get data at 2 Hz: keep the time axis moving smoothly in between.
      if ((!dirty && !(st.readOnly && pclock.rate > 0)) || document.hidden) return;
      dirty = false;
      const now = clockNow();
      for (const [k, u] of Object.entries(uplots)) {
        u.batch(() => {
          u.setData(data[k], false);
          u.setScale("x", { min: now - WINDOW_S, max: now });
        });
      }
      metrics.plotRedraws++;
    }

    return { init, push, data, clear, clockNow, get uplots() { return uplots; } };
  })();

  // ------------------------------------------------------------------ controls

  function stiffness(mode) { return command(mode === "rigid" ? "RIGID" : "FLEXIBLE", "/api/vsl/stiffness", { mode }); }
  function estop() {
    const b = $("estop");
    b.classList.add("active");
    setTimeout(() => b.classList.remove("active"), 600);
    return command("ARMS STOP", "/api/estop", undefined, { relay: "estop" });
  }

  async function loadMeta() {
    // Retried until the server answers: the page may load before the ground station is up.
    for (let delay = 500; ; delay = Math.min(delay * 2, 5000)) {
      try {
        const r = await fetch("/api/meta", { headers: { "Accept": "application/json" } });
        if (r.ok) {
          const m = await r.json();
          LINKS = m.links.map((l) => [l.name, l.label]);
          JOINT_LIMITS_DEG = m.joint_limits_deg;
          return;
        }
      } catch (e) { /* not reachable yet */ }
      await new Promise((res) => setTimeout(res, delay));
    }
  }

  function buildVirtualLeader() {
    const box = $("vleader-sliders");
    for (const arm of ["L", "R"]) for (let j = 0; j < 4; j++) {
      const [lo, hi] = JOINT_LIMITS_DEG[arm][j];
      const label = document.createElement("span"); label.textContent = `${arm}${j + 1}`;
      const input = document.createElement("input");
      Object.assign(input, { type: "range", min: lo, max: hi, step: 1, value: 0, id: `vl-${arm}${j}` });
      input.setAttribute("aria-label", `virtual leader ${arm}${j + 1}`);
      const out = document.createElement("output"); out.textContent = "0°";
      input.addEventListener("input", () => { out.textContent = `${input.value}°`; });
      box.append(label, input, out);
    }
  }
  function virtualLeaderBody() {
    const q = (arm) => [0, 1, 2, 3].map((j) => Number($(`vl-${arm}${j}`).value) / DEG);
    return { q_left: q("L"), q_right: q("R") };
  }
  let vlTimer = null, vlBusy = false;
  async function sendVirtualLeader(quiet) {
    if (vlBusy) return;  // one request in flight at a time: never queue up stale poses
    vlBusy = true;
    try {
      const r = await command("virtual leader", "/api/teleop/virtual_leader", virtualLeaderBody(), { quiet });
      setText($("vleader-status"), `last: ${describe(r.status, r.body)}`);
      if (quiet && r.status !== 0 && (r.status < 200 || r.status >= 300)) {
        $("vleader-stream").checked = false; clearInterval(vlTimer); vlTimer = null;
      }
    } finally { vlBusy = false; }
  }

  // ------------------------------------------------------------------ parameters panel

  /** The autopilot's parameters (GET /api/vehicle/params, 202 with progress while downloading):
   * a filtered list; a row selects, the value is written with a hold-to-confirm: a PUT, confirmed
   * by the autopilot's echoed PARAM_VALUE. */
  const params = (() => {
    const MAX_ROWS = 300;
    let list = new Map();  // name -> {name, value, type, range}
    let selected = null, loading = false, loaded = false;
    async function http(method, url, body) {
      const headers = { "Accept": "application/json" };
      if (body !== undefined) headers["Content-Type"] = "application/json";
      if (st.token) headers["Authorization"] = `Bearer ${st.token}`;
      try {
        const ctl = new AbortController();
        const timer = setTimeout(() => ctl.abort(), 15000);
        const r = await fetch(url, { method, headers, body: body === undefined ? undefined : JSON.stringify(body), signal: ctl.signal });
        clearTimeout(timer);
        let data = null;
        try { data = await r.json(); } catch (_) { data = null; }
        return { status: r.status, body: data };
      } catch (_) { return { status: 0, body: null }; }
    }
    const status = (text, cls = "pill") => { setText($("params-status"), text); setClass($("params-status"), cls); };
    const show = (v) => (Number.isInteger(v) ? String(v) : String(Number(v.toPrecision(7))));
    function render() {
      const tb = $("params-table").tBodies[0];
      const q = $("params-filter").value.trim().toUpperCase();
      const names = [...list.keys()].filter((n) => !q || n.includes(q)).sort();
      tb.textContent = "";
      for (const n of names.slice(0, MAX_ROWS)) {
        const p = list.get(n);
        const tr = document.createElement("tr");
        tr.dataset.name = n;
        if (n === selected) tr.className = "sel";
        const th = document.createElement("th"); th.textContent = n;
        const td = document.createElement("td"); td.className = "pv"; td.textContent = show(p.value);
        tr.append(th, td);
        tb.appendChild(tr);
      }
      if (names.length > MAX_ROWS) {
        const tr = document.createElement("tr"); const td = document.createElement("td");
        td.colSpan = 2; td.className = "muted"; td.textContent = `${names.length - MAX_ROWS} more: narrow the filter`;
        tr.appendChild(td); tb.appendChild(tr);
      } else if (!names.length) {
        const tr = document.createElement("tr"); const td = document.createElement("td");
        td.colSpan = 2; td.className = "muted"; td.textContent = loaded ? "no parameter matches (Enter: ask the autopilot)" : "loading...";
        tr.appendChild(td); tb.appendChild(tr);
      }
    }
    function take(items) { for (const p of items || []) list.set(p.name, p); }
    function select(name) {
      const p = list.get(name);
      if (!p) return;
      selected = name;
      setText($("param-sel-name"), name);
      const rng = p.range ? `, ${p.range[0]}..${p.range[1]}` : "";
      setText($("param-sel-info"), `${p.type}${rng}`);
      const inp = $("param-value");
      inp.disabled = false; $("btn-param-set").disabled = false;
      inp.value = show(p.value);
      inp.step = p.type && p.type !== "REAL32" && p.type !== "REAL64" ? "1" : "any";
      if (p.range) { inp.min = p.range[0]; inp.max = p.range[1]; } else { inp.removeAttribute("min"); inp.removeAttribute("max"); }
      render();
    }
    async function load(refresh) {
      if (loading) return;
      loading = true;
      try {
        let first = true;
        for (;;) {
          const q = new URLSearchParams({ wait: "2" });
          if (refresh && first) q.set("refresh", "true");
          first = false;
          const r = await http("GET", `/api/vehicle/params?${q}`);
          if (r.status === 200 || r.status === 202) {
            take(r.body.params);
            status(`${r.body.received} / ${r.body.total ?? "?"}`, r.status === 200 ? "pill ok" : "pill warn");
            render();
            if (r.status === 200) { loaded = true; break; }
            continue;  // still downloading: the server waited up to 2 s; ask again
          }
          if (r.status === 429 && list.size) {  // a download moments ago: the list shown is that one
            toast("refused", `parameters: ${describe(r.status, r.body)}`);
            status(`${list.size} / ${list.size}`, "pill ok");
            break;
          }
          if (r.status === 401) askToken("Reading parameters from the aircraft needs the token.");
          status(r.status === 503 ? "no vehicle" : `error ${r.status}`, "pill bad");
          loaded = true; render();
          break;
        }
      } finally { loading = false; }
    }
    async function readOne(name) {
      const r = await http("GET", `/api/vehicle/params/${encodeURIComponent(name)}?refresh=true`);
      if (r.status === 200) { take([r.body]); loaded = true; select(r.body.name); return; }
      toast("error", `${name}: ${describe(r.status, r.body)}`);
    }
    async function write() {
      if (!selected) return;
      const name = selected, value = Number($("param-value").value);
      if ($("param-value").value.trim() === "" || !Number.isFinite(value)) { toast("error", `${name}: not a number`); return; }
      const r = await http("PUT", `/api/vehicle/params/${encodeURIComponent(name)}`, { value });
      const kind = r.status === 200 ? "ok" : (r.status === 409 ? "refused" : "error");
      const text = r.status === 0 ? "no answer from the ground station" : describe(r.status, r.body);
      logCommand(`param ${name} = ${value}`, kind, text);
      toast(kind, `${name} = ${value}: ${text}`);
      if (r.status === 200) { const p = list.get(name); if (p) p.value = r.body.value; select(name); }
      if (r.status === 401) askToken("The ground station refused the command: a valid token is required.");
    }
    function setup() {
      const card = $("params-card");
      card.addEventListener("toggle", () => { if (card.open && !loaded) load(false); });
      $("btn-params-load").addEventListener("click", () => load(true));
      $("params-filter").addEventListener("input", render);
      $("params-filter").addEventListener("keydown", (ev) => {
        if (ev.key !== "Enter") return;
        ev.preventDefault();
        const q = $("params-filter").value.trim().toUpperCase();
        if (list.has(q)) select(q);
        else if (/^[A-Z0-9_]{1,16}$/.test(q)) readOne(q);
      });
      $("params-table").addEventListener("click", (ev) => {
        const tr = ev.target.closest("tr");
        if (tr && tr.dataset.name) select(tr.dataset.name);
      });
      holdActions["btn-param-set"] = write;
    }
    return { setup, load, select, get count() { return list.size; } };
  })();

  function setupControls() {
    $("btn-flexible").addEventListener("click", () => stiffness("flexible"));
    $("btn-rigid").addEventListener("click", () => stiffness("rigid"));
    const slider = $("sigma-slider");
    slider.addEventListener("input", () => setText($("sigma-slider-val"), Number(slider.value).toFixed(2)));
    $("btn-sigma").addEventListener("click", () => command(`σ ${Number(slider.value).toFixed(2)}`, "/api/vsl/stiffness", { sigma: Number(slider.value) }));
    $("estop").addEventListener("click", estop);
    $("btn-teleop-enable").addEventListener("click", () => command("teleop enable", "/api/teleop/enable", undefined, { relay: "enable" }));
    $("btn-teleop-disable").addEventListener("click", () => command("teleop disable", "/api/teleop/disable", undefined, { relay: "disable" }));
    $("btn-mode").addEventListener("click", () => command(`mode ${$("mode-select").value}`, "/api/vehicle/mode", { mode: $("mode-select").value }));
    holdActions["btn-arm"] = () => command("arm", "/api/vehicle/arm");
    holdActions["btn-disarm"] = () => command("disarm", "/api/vehicle/disarm");
    holdActions["btn-kill"] = () => command("KILL motors", "/api/vehicle/kill", { confirm: true });
    params.setup();
    $("btn-hold").addEventListener("click", () => command("BRAKE", "/api/vehicle/hold", {}));
    setupHoldConfirm();
    $("btn-ack-all").addEventListener("click", () => command("ack all", "/api/alarms/ack", { id: "*" }));
    $("btn-rec-start").addEventListener("click", () => command("record start", "/api/record/start"));
    $("btn-rec-stop").addEventListener("click", () => command("record stop", "/api/record/stop"));
    $("btn-marker").addEventListener("click", () => {
      const text = $("marker-text").value.trim() || "marker";
      command(`marker "${text}"`, "/api/record/marker", { text });
      $("marker-text").value = "";
    });
    for (const id of ["btn-marker-pickup", "btn-marker-release"]) {
      $(id).addEventListener("click", async () => {
        const text = $(id).dataset.marker;
        const r = await command(`marker "${text}"`, "/api/record/marker", { text });
        if (r.status >= 200 && r.status < 300) setText($("rec-last-marker"), `last: ${text} at ${new Date().toLocaleTimeString()}`);
      });
    }
    // Scheduler: the button toggles (and, when an operator command has suspended it, re-enabling
    // hands control back at once); the policy applies on change.
    $("btn-sched-toggle").addEventListener("click", () => {
      const sc = st.lastState && st.lastState.scheduler;
      const enable = !(sc && sc.enabled && !sc.overridden);
      command(enable ? "auto stiffness on" : "auto stiffness off", "/api/scheduler", { enabled: enable });
    });
    $("sched-policy").addEventListener("change", (ev) => {
      command(`auto stiffness policy ${ev.target.value}`, "/api/scheduler", { policy: ev.target.value });
      ev.target.blur();
    });
    // Replay: play/pause, seek on release of the slider, speed.
    $("btn-replay-toggle").addEventListener("click", () => {
      const playing = st.replay && st.replay.state === "playing";
      command(playing ? "replay pause" : "replay play", playing ? "/api/replay/pause" : "/api/replay/play", undefined, { quiet: true });
    });
    const seek = $("replay-seek");
    seek.addEventListener("input", () => {
      replaySeeking = true;
      setText($("replay-time"), `${Number(seek.value).toFixed(1)} / ${Number(seek.max).toFixed(1)} s`);
    });
    seek.addEventListener("change", async () => {
      await command(`replay seek ${Number(seek.value).toFixed(1)} s`, "/api/replay/seek", { t_s: Number(seek.value) }, { quiet: true });
      replaySeeking = false;
    });
    $("replay-speed").addEventListener("change", (ev) => {
      command(`replay speed ${ev.target.value}×`, "/api/replay/speed", { speed: Number(ev.target.value) }, { quiet: true });
      ev.target.blur();
    });
    $("btn-vleader-enable").addEventListener("click", () => command("teleop enable (virtual leader)", "/api/teleop/enable", { source: "virtual" }, { relay: "enable" }));
    $("btn-vleader-send").addEventListener("click", () => sendVirtualLeader(false));
    $("btn-vleader-zero").addEventListener("click", () => {
      document.querySelectorAll("#vleader-sliders input").forEach((i) => { i.value = 0; i.dispatchEvent(new Event("input")); });
    });
    $("vleader-stream").addEventListener("change", (ev) => {
      clearInterval(vlTimer); vlTimer = null;
      if (ev.target.checked) vlTimer = setInterval(() => sendVirtualLeader(true), 100);
      else setText($("vleader-status"), "not sending");
    });

    document.addEventListener("keydown", (ev) => {
      if (ev.ctrlKey || ev.metaKey || ev.altKey) return;
      const tag = (ev.target && ev.target.tagName) || "";
      const typing = (tag === "INPUT" && !["range", "checkbox", "button"].includes(ev.target.type)) || tag === "TEXTAREA" || tag === "SELECT";
      if (!$("token-dialog").classList.contains("hidden")) return;  // typing a token
      if (ev.key === "Escape" || (ev.key === " " && !typing)) { ev.preventDefault(); if (!ev.repeat) estop(); return; }
      if (typing || ev.repeat) return;
      if (ev.key === "f" || ev.key === "F") { ev.preventDefault(); stiffness("flexible"); }
      else if (ev.key === "r" || ev.key === "R") { ev.preventDefault(); stiffness("rigid"); }
    });
    // Space's default on a focused button is a click on keyup: never let it press that button too.
    document.addEventListener("keyup", (ev) => {
      const tag = (ev.target && ev.target.tagName) || "";
      if (ev.key === " " && (tag === "BUTTON" || tag === "SUMMARY")) ev.preventDefault();
    });
    // Back from sleep, or the network is back: reconnect now rather than after the backoff.
    document.addEventListener("visibilitychange", () => { if (!document.hidden && !st.readOnly && !st.authFailed && (!st.ws || st.ws.readyState !== WebSocket.OPEN)) connect(true); });
    window.addEventListener("online", () => { if (!st.readOnly && !st.authFailed) connect(true); });
    window.addEventListener("pagehide", () => dropSocket());  // no orphaned socket on navigation
  }

  function start() {
    loadMeta().then(() => { buildLinks(); buildVirtualLeader(); if (st.lastState) renderLinks(st.lastState.links || {}); });
    speech.setup();
    pad.setup();
    setupToken();
    setupControls();
    plots.init();
    setInterval(watchdog, 250);
    connect(true);
  }

  return { start, st, metrics, plots, connect, command, viserUrlFor, speech, pad };
})();

window.GS = GS;
document.addEventListener("DOMContentLoaded", GS.start);
