// The observers' fleet view: polls GET /api/fleet (read-only, no token) and draws a card per vehicle.
"use strict";
const POLL_MS = 500;
const cards = new Map();

function el(tag, cls, text) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (text !== undefined) e.textContent = text;
  return e;
}

function chip(text, kind) { return el("span", "chip" + (kind ? " " + kind : ""), text); }

function card(id) {
  let c = cards.get(id);
  if (c) return c;
  const root = el("section", "vcard");
  root.dataset.vehicle = id;
  const title = el("h2");
  title.append(el("span", "", id));
  const status = chip("…");
  title.append(status);
  const links = el("div", "row links");
  const flight = el("div", "row");
  const vslRow = el("div", "row");
  const bar = el("div", "sigma");
  const fill = el("div");
  bar.append(fill);
  const sigmaText = el("span", "vsl-text");
  vslRow.append(el("span", "muted", "σ"), bar, sigmaText);
  const teleop = el("div", "row");
  const plot = el("canvas", "plot");
  plot.width = 320; plot.height = 90;
  const alarms = el("ul", "alarms");
  root.append(title, links, flight, vslRow, teleop, plot, alarms);
  document.getElementById("fleet").append(root);
  c = { root, status, links, flight, fill, sigmaText, teleop, plot, alarms };
  cards.set(id, c);
  return c;
}

function draw(canvas, history) {
  const g = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height;
  g.clearRect(0, 0, w, h);
  if (!history.length) return;
  const t0 = -60;
  const x = (t) => ((t - t0) / -t0) * w;
  // sigma 0..1 (violet), altitude scaled to its own range (grey)
  const alts = history.map((p) => p[2]).filter((a) => a !== null);
  const lo = alts.length ? Math.min(...alts) : 0, hi = alts.length ? Math.max(...alts) : 1;
  const span = Math.max(hi - lo, 0.5);
  const line = (idx, color, scale) => {
    g.strokeStyle = color; g.lineWidth = 2; g.beginPath();
    let started = false;
    for (const p of history) {
      if (p[idx] === null) { started = false; continue; }
      const y = h - 4 - scale(p[idx]) * (h - 8);
      if (started) g.lineTo(x(p[0]), y); else { g.moveTo(x(p[0]), y); started = true; }
    }
    g.stroke();
  };
  line(2, "#8b95a3", (a) => (a - lo) / span);
  line(1, "#9b59d0", (s) => s);
}

function render(data) {
  const broker = document.getElementById("broker");
  broker.textContent = data.broker ? "broker " + data.broker : "broker lost";
  broker.className = "link " + (data.broker ? "up" : "down");
  const ids = Object.keys(data.vehicles);
  document.getElementById("empty").classList.toggle("hidden", ids.length > 0);
  for (const id of ids) {
    const v = data.vehicles[id];
    const c = card(id);
    const online = v.online;
    c.root.classList.toggle("offline", !online);
    c.status.textContent = online ? "online" : (v.status === "offline" ? "offline" : "silent " + Math.round(v.age_s) + " s");
    c.status.className = "chip " + (online ? "ok" : "bad");
    c.links.replaceChildren(...Object.entries(v.links).map(([n, up]) => chip(n, up ? "ok" : "bad")));
    const bat = v.battery && v.battery.remaining_pct !== null && v.battery.remaining_pct !== undefined
      ? Math.round(v.battery.remaining_pct) + " %" : "—";
    c.flight.replaceChildren(chip(v.mode || "no mode"), chip(v.armed ? "ARMED" : "DISARMED", v.armed ? "warn" : ""),
      chip("battery " + bat));
    const s = v.sigma === null ? 0 : v.sigma;
    c.fill.style.width = (100 * s).toFixed(0) + "%";
    const target = v.sigma_target === null ? "" : " → " + v.sigma_target.toFixed(2);
    const pct = v.moving && v.progress ? " (" + Math.round(100 * (v.progress.progress || 0)) + " %)" : "";
    c.sigmaText.textContent = (v.sigma === null ? "—" : v.sigma.toFixed(2)) + (v.moving ? target + pct : "");
    const ts = v.teleop.state || "—";
    c.teleop.replaceChildren(el("span", "muted", "teleop"),
      chip(ts, ts === "tracking" ? "ok" : (ts === "hold" || ts === "estop") ? "bad" : ""),
      el("span", "muted", v.teleop.reason || ""));
    c.alarms.replaceChildren(...v.alarms.map((a) => el("li", "", (a.source ? a.source + ": " : "") + a.text)));
    draw(c.plot, v.history);
  }
}

async function poll() {
  try {
    const r = await fetch("/api/fleet", { cache: "no-store" });
    if (r.ok) render(await r.json());
  } catch (e) {
    const broker = document.getElementById("broker");
    broker.textContent = "fleet view unreachable";
    broker.className = "link down";
  }
  setTimeout(poll, POLL_MS);
}
poll();
