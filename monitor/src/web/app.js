// rtg-monitor's dashboard. Events from /events (web.rs): a "snapshot"
// holds every trace the monitor keeps, an "update" the points since the
// last tick; each series' points are numbered, so a point the page already
// has is never counted or drawn twice.
"use strict";

const KEEP = 2000;        // points kept per series (20 s at 100 Hz)
const WINDOW_S = 10;      // the charts show the last 10 s of sample time

const cranes = new Map(); // crane id -> { twist: [], twistNext, command: [], commandNext }
let fleet = [];
let selected = null;
let pointsReceived = 0;
let updatesReceived = 0;
let dirty = true;

function series(id) {
  let s = cranes.get(id);
  if (!s) {
    s = { twist: [], twistNext: 0, command: [], commandNext: 0 };
    cranes.set(id, s);
  }
  return s;
}

// Appends the points numbered first, first+1, ... that are new.
function merge(list, next, first, points) {
  for (let i = 0; i < points.length; i++) {
    const n = first + i;
    if (n < next) continue;
    list.push(points[i]);
    next = n + 1;
    pointsReceived++;
  }
  if (list.length > KEEP) list.splice(0, list.length - KEEP);
  return next;
}

function take(message, isSnapshot) {
  fleet = message.fleet;
  if (isSnapshot) {
    // A monitor that restarted numbers its points from 0 again.
    for (const p of message.points) {
      const s = series(p.crane);
      if (p.twist_first + p.twist.length < s.twistNext || p.command_first + p.command.length < s.commandNext) {
        cranes.delete(p.crane);
      }
    }
  }
  document.getElementById("malformed").textContent = message.malformed;
  for (const p of message.points) {
    const s = series(p.crane);
    s.twistNext = merge(s.twist, s.twistNext, p.twist_first, p.twist);
    s.commandNext = merge(s.command, s.commandNext, p.command_first, p.command);
  }
  if (selected === null && fleet.length > 0) selected = fleet[0].crane;
  document.getElementById("points-received").textContent = pointsReceived;
  dirty = true;
}

function fmt(v, digits) {
  return v === null || v === undefined ? "–" : v.toFixed(digits);
}

function drawTable() {
  const body = document.querySelector("#fleet tbody");
  body.replaceChildren();
  for (const c of fleet) {
    const tr = document.createElement("tr");
    tr.className = "crane" + (c.crane === selected ? " selected" : "") + (c.faults.length ? " fault" : "");
    tr.dataset.crane = c.crane;
    const cells = [
      [c.crane, ""], [fmt(c.twist_angle_deg, 3), ""], [fmt(c.command_m, 4), ""],
      [c.law ?? "–", "text"], [c.irl_updates ?? "–", ""], [fmt(c.round_trip_p99_us, 0), ""],
      [c.missed_deadlines ?? "–", ""], [c.messages, ""],
      [c.alive.join(", ") + (c.blind_spots.length ? " (cannot see the controller)" : ""), "text"],
      [c.faults.length ? c.faults.join(", ") : "none", "text"],
    ];
    for (const [text, cls] of cells) {
      const td = document.createElement("td");
      td.textContent = text;
      if (cls) td.className = cls;
      tr.appendChild(td);
    }
    tr.onclick = () => { selected = c.crane; dirty = true; };
    body.appendChild(tr);
  }
}

function drawChart(canvas, points, label, unit, colour, tEnd) {
  const g = canvas.getContext("2d");
  const w = canvas.width, h = canvas.height;
  const left = 70, right = 15, top = 22, bottom = 28;
  g.clearRect(0, 0, w, h);
  const shown = points.filter(p => p[0] >= tEnd - WINDOW_S);
  let lo = -1e-3, hi = 1e-3;
  for (const p of shown) { lo = Math.min(lo, p[1]); hi = Math.max(hi, p[1]); }
  const pad = 0.1 * (hi - lo);
  lo -= pad; hi += pad;
  const x = t => left + (t - (tEnd - WINDOW_S)) / WINDOW_S * (w - left - right);
  const y = v => top + (hi - v) / (hi - lo) * (h - top - bottom);
  g.strokeStyle = "#ccc"; g.fillStyle = "#444"; g.font = "12px sans-serif";
  g.beginPath();
  for (let i = 0; i <= 4; i++) {
    const v = lo + i * (hi - lo) / 4;
    g.moveTo(left, y(v)); g.lineTo(w - right, y(v));
    g.fillText(v.toPrecision(3), 4, y(v) + 4);
  }
  for (let s = 0; s <= WINDOW_S; s += 2) {
    const t = tEnd - WINDOW_S + s;
    g.moveTo(x(t), top); g.lineTo(x(t), h - bottom);
    g.fillText(t.toFixed(0) + " s", x(t) - 10, h - 8);
  }
  g.stroke();
  g.strokeStyle = "#888"; g.beginPath(); g.moveTo(left, y(0)); g.lineTo(w - right, y(0)); g.stroke();
  g.fillStyle = colour; g.fillText(label + " / " + unit, left, 14);
  g.strokeStyle = colour; g.lineWidth = 1.5; g.beginPath();
  shown.forEach((p, i) => (i ? g.lineTo(x(p[0]), y(p[1])) : g.moveTo(x(p[0]), y(p[1]))));
  g.stroke(); g.lineWidth = 1;
}

function draw() {
  if (dirty) {
    dirty = false;
    document.getElementById("updates-received").textContent = updatesReceived;
    drawTable();
    const s = selected === null ? null : cranes.get(selected);
    const summary = fleet.find(c => c.crane === selected);
    if (s) {
      document.getElementById("crane-title").textContent = "crane " + selected;
      const last = s.twist.length ? s.twist[s.twist.length - 1][0] : 0;
      const tEnd = Math.max(last, WINDOW_S);
      drawChart(document.getElementById("twist-chart"), s.twist, "twist angle", "deg", "#1f5fbf", tEnd);
      drawChart(document.getElementById("command-chart"), s.command, "skew command", "m", "#c0392b", tEnd);
    }
    document.getElementById("services").textContent = summary ? summary.services.join(" · ") : "";
    document.getElementById("blind-spots").textContent =
      summary && summary.blind_spots.length ? "cannot see: " + summary.blind_spots.join("; ") : "";
  }
  requestAnimationFrame(draw);
}

const events = new EventSource("/events");
const connection = document.getElementById("connection");
events.onopen = () => { connection.textContent = "live"; connection.className = ""; };
events.onerror = () => { connection.textContent = "monitor unreachable, retrying"; connection.className = "bad"; };
events.addEventListener("snapshot", e => take(JSON.parse(e.data), true));
events.addEventListener("update", e => { updatesReceived++; take(JSON.parse(e.data), false); });
requestAnimationFrame(draw);
