// leadthrough teach pendant: draws the pushed state every animation frame, sends the operator's requests.
// Plain JS, no build step. Every number shown comes from the bus (see leadthrough/pendant/bus.py).
"use strict";

const P = { config: null, role: null, user: null, refusedMsg: "", state: null, frames: 0, fps: 0, draws: 0, updates: 0, ws: null, bg: null,
            drag: null, replayTimer: null, lastEvent: 0 };
window.pendant = P; // for scripts and tests: animation frames, redraws (while live), their fps, states received, newest state

const $ = (id) => document.getElementById(id);
const ws = $("ws"), ctx = ws.getContext("2d");
const kc = $("kappa"), kctx = kc.getContext("2d");

function send(obj) {
  if (P.ws && P.ws.readyState === WebSocket.OPEN) P.ws.send(JSON.stringify(obj));
}

function connect() {
  const sock = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  P.ws = sock;
  sock.onopen = () => {
    $("conn").textContent = "connected"; $("conn").className = "badge ok";
    $("stop").disabled = false; $("stop").textContent = "STOP · brake";
  };
  sock.onclose = (ev) => {
    $("conn").textContent = "disconnected"; $("conn").className = "badge off";
    // a STOP that cannot reach the robot must not look as if it could
    $("stop").disabled = true; $("stop").textContent = "not connected: use the cell's e-stop";
    if (ev.code === 1008) { location.reload(); return; } // the session ended: the sign-in form
    // refused at the handshake (the pendant restarted: every session ended) or the pendant is away
    fetch("/api/config", { cache: "no-store" })
      .then((r) => { if (r.status === 401) location.reload(); else setTimeout(connect, 1000); })
      .catch(() => setTimeout(connect, 1000));
  };
  sock.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.config) { P.config = msg.config; P.bg = null; $("robot").textContent = msg.config.robot; }
    if (msg.role) { P.role = msg.role; P.user = msg.user; applyRole(); }
    if (msg.refused) { P.refusedMsg = msg.refused; $("refused").textContent = `refused: ${msg.refused}`; }
    if (msg.state) { P.state = msg.state; P.updates++; }
  };
}

// What this page's role may press (the server checks every request again; this only greys out
// what it would refuse). STOP is never greyed out.
const RANK = { viewer: 0, operator: 1, engineer: 2 };
function may(needed) { return P.role !== null && RANK[P.role] >= RANK[needed]; }
function applyRole() {
  $("who").textContent = `${P.user} · ${P.role}`;
  for (const id of ["teach-start", "teach-stop", "teach-name", "replay", "paths", "speed"]) $(id).disabled = !may("operator");
  for (const id of ["sup-on", "sup-off"]) $(id).disabled = !may("engineer");
  $("speed").max = may("engineer") ? "4" : "1";
  $("hint").textContent = may("operator") ? $("hint").dataset.operator : "Signed in as a viewer: you can watch and press STOP.";
}

// ------------------------------------------------------------------ workspace geometry
function scale() {
  const c = P.config, reach = c.links[0] + c.links[1];
  return { s: (ws.width / 2 - 20) / (reach + 0.02), cx: ws.width / 2, cy: ws.height / 2 };
}
function toPx(x, y) { const t = scale(); return [t.cx + x * t.s, t.cy - y * t.s]; }
function toWorld(px, py) { const t = scale(); return [(px - t.cx) / t.s, (t.cy - py) / t.s]; }
function fk(q1, q2) {
  const [l1, l2] = P.config.links;
  return [l1 * Math.cos(q1) + l2 * Math.cos(q1 + q2), l1 * Math.sin(q1) + l2 * Math.sin(q1 + q2)];
}

// The reachable workspace, drawn once into the canvas under the arm's: every (q1, q2) in the
// joint ranges, coloured by zone (so a frame redraws only the arm, not 25 000 dots).
function background() {
  const c = P.config, off = $("ws-bg");
  const g = off.getContext("2d");
  g.clearRect(0, 0, off.width, off.height);
  const [r1, r2] = c.ranges, [c1, c2] = c.critical, sing = c.elbow_at_band[1];
  const n = 160;
  for (let i = 0; i <= n; i++) {
    const q1 = r1[0] + (r1[1] - r1[0]) * i / n;
    for (let j = 0; j <= n; j++) {
      const q2 = r2[0] + (r2[1] - r2[0]) * j / n;
      const [x, y] = fk(q1, q2), [px, py] = toPx(x, y);
      let col = "rgba(120,140,160,0.10)";
      if (q1 < c1[0] || q1 > c1[1] || q2 < c2[0] || q2 > c2[1]) col = "rgba(230,140,0,0.16)";
      if (Math.abs(q2) < sing) col = "rgba(220,50,50,0.22)";
      g.fillStyle = col; g.fillRect(px - 1.5, py - 1.5, 3, 3);
    }
  }
  const t = scale(), [l1, l2] = c.links;
  // the singular locus: the stretched arm (kappa = 0), a circle of radius l1 + l2
  g.setLineDash([6, 5]); g.strokeStyle = "#e53935"; g.lineWidth = 1.5;
  g.beginPath(); g.arc(t.cx, t.cy, (l1 + l2) * t.s, 0, 2 * Math.PI); g.stroke();
  // joint 1's range ends and critical-zone edges, as rays from the base
  for (const [a, colr] of [[r1[0], "#ef5350"], [r1[1], "#ef5350"], [c1[0], "#ffb74d"], [c1[1], "#ffb74d"]]) {
    g.strokeStyle = colr; g.beginPath(); g.moveTo(t.cx, t.cy);
    const [px, py] = toPx((l1 + l2) * Math.cos(a), (l1 + l2) * Math.sin(a)); g.lineTo(px, py); g.stroke();
  }
  g.setLineDash([]);
  g.fillStyle = "#8895a3"; g.font = "11px sans-serif";
  g.fillText("reachable", 8, 16);
  g.fillStyle = "#ffb74d"; g.fillText("joint critical zones", 8, 30);
  g.fillStyle = "#ef5350"; g.fillText("singular zone · - - singular locus (κ = 0) · joint-1 range ends", 8, 44);
  return off;
}

function arrow(g, x0, y0, x1, y1, col) {
  const a = Math.atan2(y1 - y0, x1 - x0), h = 9;
  g.strokeStyle = col; g.fillStyle = col; g.lineWidth = 3;
  g.beginPath(); g.moveTo(x0, y0); g.lineTo(x1, y1); g.stroke();
  g.beginPath(); g.moveTo(x1, y1);
  g.lineTo(x1 - h * Math.cos(a - 0.4), y1 - h * Math.sin(a - 0.4));
  g.lineTo(x1 - h * Math.cos(a + 0.4), y1 - h * Math.sin(a + 0.4)); g.closePath(); g.fill();
}

function drawWorkspace(st) {
  ctx.clearRect(0, 0, ws.width, ws.height);
  if (!P.config) return;
  if (!P.bg) P.bg = background();
  if (!st || !st.q) return;
  const d = st.damping || {}, zones = d.joint_zones || [false, false];
  const [bx, by] = toPx(0, 0), [ex, ey] = toPx(st.elbow[0], st.elbow[1]), [tx, ty] = toPx(st.ee[0], st.ee[1]);
  ctx.lineCap = "round";
  ctx.strokeStyle = zones[0] ? "#ffb74d" : "#90a4ae"; ctx.lineWidth = 10;
  ctx.beginPath(); ctx.moveTo(bx, by); ctx.lineTo(ex, ey); ctx.stroke();
  ctx.strokeStyle = d.singular_zone ? "#ef5350" : (zones[1] ? "#ffb74d" : "#b0bec5"); ctx.lineWidth = 8;
  ctx.beginPath(); ctx.moveTo(ex, ey); ctx.lineTo(tx, ty); ctx.stroke();
  for (const [x, y, r] of [[bx, by, 9], [ex, ey, 7], [tx, ty, 5]]) {
    ctx.fillStyle = "#263238"; ctx.strokeStyle = "#eceff1"; ctx.lineWidth = 2;
    ctx.beginPath(); ctx.arc(x, y, r, 0, 2 * Math.PI); ctx.fill(); ctx.stroke();
  }
  const h = st.hand;
  if (h && h.engaged) { // the simulated hand and its spring to the handle
    const [hx, hy] = toPx(h.anchor[0], h.anchor[1]);
    ctx.strokeStyle = "#4dd0e1"; ctx.lineWidth = 1.5; ctx.setLineDash([3, 3]);
    ctx.beginPath(); ctx.moveTo(tx, ty); ctx.lineTo(hx, hy); ctx.stroke(); ctx.setLineDash([]);
    ctx.fillStyle = "#4dd0e1"; ctx.beginPath(); ctx.arc(hx, hy, 6, 0, 2 * Math.PI); ctx.fill();
  }
  if (P.drag) { // where the mouse wants the hand
    const [mx, my] = toPx(P.drag.x, P.drag.y);
    ctx.strokeStyle = "#fff176"; ctx.lineWidth = 1.5;
    ctx.beginPath(); ctx.arc(mx, my, 9, 0, 2 * Math.PI); ctx.moveTo(mx - 13, my); ctx.lineTo(mx + 13, my);
    ctx.moveTo(mx, my - 13); ctx.lineTo(mx, my + 13); ctx.stroke();
  }
  const f = st.force && st.force.f;
  if (f) { // the handle force, 8 mm per newton, at most 25 cm long
    const n = Math.hypot(f[0], f[1]), k = Math.min(0.008, 0.25 / Math.max(n, 1e-9));
    const [fx, fy] = toPx(st.ee[0] + k * f[0], st.ee[1] + k * f[1]);
    if (n > 0.5) arrow(ctx, tx, ty, fx, fy, "#76ff03");
  }
  ctx.fillStyle = "#cfd8dc"; ctx.font = "12px ui-monospace, monospace";
  const deg = (r) => (r * 180 / Math.PI).toFixed(1);
  ctx.fillText(`q = (${deg(st.q[0])}°, ${deg(st.q[1])}°)  tool (${st.ee[0].toFixed(3)}, ${st.ee[1].toFixed(3)}) m`, 8, ws.height - 10);
}

let drawnKappa = null;
function drawKappa(d) {
  const k = d ? d.kappa : null;
  if (k === drawnKappa && P.config) return; // unchanged: the gauge stays as drawn
  drawnKappa = k;
  const g = kctx, W = kc.width, H = kc.height, cx = W / 2, cy = H - 18, r = 88;
  g.clearRect(0, 0, W, H);
  if (!P.config) return;
  const kmax = 0.5, ang = (k) => Math.PI + Math.PI * Math.min(Math.max(k, 0), kmax) / kmax;
  const [lo, hi] = P.config.kappa_bands;
  const seg = (a, b, col) => { g.strokeStyle = col; g.lineWidth = 16; g.beginPath(); g.arc(cx, cy, r, ang(a), ang(b)); g.stroke(); };
  seg(0, P.config.kappa_min, "#7f0000"); seg(P.config.kappa_min, lo, "#e53935");
  seg(lo, hi, "#fb8c00"); seg(hi, kmax, "#2e7d32");
  g.fillStyle = "#9fb0c2"; g.font = "10px sans-serif";
  for (const k of [0, lo, hi, kmax]) {
    const a = ang(k); g.fillText(k.toFixed(2), cx + (r + 14) * Math.cos(a) - 10, cy + (r + 14) * Math.sin(a));
  }
  if (d) {
    const a = ang(d.kappa);
    g.strokeStyle = "#fff"; g.lineWidth = 3; g.beginPath(); g.moveTo(cx, cy);
    g.lineTo(cx + (r + 6) * Math.cos(a), cy + (r + 6) * Math.sin(a)); g.stroke();
  }
}

function bar(id, v, max) {
  const el = $(id); el.style.width = `${Math.min(100, 100 * Math.max(v, 0) / max)}%`;
}

function panel(st) {
  const c = P.config;
  if (!st || !c) return;
  $("t-value").textContent = st.t !== undefined ? st.t.toFixed(3) : "—";
  const d = st.damping;
  if (d) {
    $("kappa-value").textContent = d.kappa.toFixed(3);
    $("bc-value").textContent = d.b_c.toFixed(1); bar("bc-bar", d.b_c, c.b_c_max);
    $("bj1-value").textContent = d.b_j[0].toFixed(2); bar("bj1-bar", d.b_j[0], c.b_j_max[0]);
    $("bj2-value").textContent = d.b_j[1].toFixed(2); bar("bj2-bar", d.b_j[1], c.b_j_max[1]);
    const z = [d.singular_zone ? "singular zone" : "", ...d.joint_zones.map((on, i) => on ? `joint ${i + 1} zone` : "")].filter(Boolean);
    $("zone-badge").textContent = z.join(", "); $("zone-badge").className = z.length ? "badge zone" : "badge";
  }
  if (st.tool_speed !== undefined) {
    const lim = c.max_speed, top = 1.5 * lim;
    $("speed-value").textContent = st.tool_speed.toFixed(3); $("speed-limit").textContent = lim.toFixed(2);
    bar("speed-bar", st.tool_speed, top);
    $("speed-bar").className = st.tool_speed > lim ? "fill speed over" : "fill speed";
    $("speed-mark").style.left = `${100 * lim / top}%`;
  }
  if (st.force) $("force-value").textContent = Math.hypot(st.force.f[0], st.force.f[1]).toFixed(1) + (st.force.taring ? " (taring)" : "");
  const mb = $("mode-banner");
  if (st.supervised === false) { mb.textContent = "BASELINE · supervisors off (conventional impedance control)"; mb.className = "badge baseline"; }
  else if (st.supervised === true) { mb.textContent = "supervised"; mb.className = "badge supervised"; }
  $("sup-on").classList.toggle("active", st.supervised === true);
  $("sup-off").classList.toggle("active", st.supervised === false);
  const stopped = st.status && st.status.estop;
  $("stop").classList.toggle("latched", !!stopped);
  $("stop").textContent = stopped ? "STOPPED · braked" : "STOP · brake";
  $("plant-badge").textContent = `${st.source || ""} plant · ${c.mode}${st.status && st.status.enabling ? " · enabling held" : ""}`;
  $("hint").style.display = c.plant === "fmu" ? "" : "none";
  const te = st.teaching || {};
  $("teach-state").textContent = te.active ? `● recording ${te.active}` : "";
  const sel = $("paths"), names = te.paths || [];
  if (sel.dataset.names !== names.join(",")) {
    const keep = sel.value; sel.innerHTML = "";
    for (const n of names) { const o = document.createElement("option"); o.value = n; o.textContent = n; sel.appendChild(o); }
    if (names.includes(keep)) sel.value = keep; else if (names.length) sel.value = names[names.length - 1];
    sel.dataset.names = names.join(",");
  }
  const rp = st.replay || {};
  $("replay-state").textContent = rp.active ? `${rp.joined ? "replaying" : "starting"} ${rp.name} ${(100 * rp.progress).toFixed(0)} %` : (rp.note || "");
  events(st.events || []);
  health(st.health || []);
}

function events(list) {
  const ol = $("events");
  for (const e of list) {
    if (e.id <= P.lastEvent) continue;
    P.lastEvent = e.id;
    const li = document.createElement("li"); li.className = e.kind;
    const what = e.zone ? `${e.zone}${e.value !== null ? ` (${e.value})` : ""}` : e.detail;
    li.textContent = `${e.t.toFixed(3)} s ${e.service} ${e.kind} ${what}`;
    ol.insertBefore(li, ol.firstChild);
    while (ol.children.length > 50) ol.removeChild(ol.lastChild);
  }
}

let healthKey = "";
function health(rows) {
  const key = JSON.stringify(rows.map((r) => [r.service, r.live, r.rate_hz, r.input_age_p99_ms, r.stale, r.dropped, r.cpu]));
  if (key === healthKey) return; // the table changes about once a second: rebuild it only then
  healthKey = key;
  const tb = $("health").querySelector("tbody"); tb.innerHTML = "";
  for (const r of rows) {
    const tr = document.createElement("tr");
    const cells = [r.service, r.live ? "live" : `silent ${r.seen_s} s`, r.rate_hz, r.input_age_p99_ms ?? "—", r.stale, r.dropped, r.cpu];
    cells.forEach((v, i) => { const td = document.createElement("td"); td.textContent = v; if (i === 1) td.className = r.live ? "live" : "dead"; tr.appendChild(td); });
    tb.appendChild(tr);
  }
}

// ------------------------------------------------------------------ the frame loop
// Redraw on every display frame while the state is live (a state came in the last 0.25 s) or the
// mouse drags; an idle page (system stopped, nothing coming) draws nothing and costs no CPU.
let fpsT0 = performance.now(), fpsN = 0, lastPanel = 0, seenUpdates = -1, lastNew = 0, drawnBg = null;
function frame(now) {
  P.frames++;
  if (P.updates !== seenUpdates) { seenUpdates = P.updates; lastNew = now; }
  if (now - lastNew < 250 || P.drag || P.bg !== drawnBg || !P.bg) {
    drawWorkspace(P.state);
    drawKappa(P.state && P.state.damping);
    drawnBg = P.bg;
    P.draws++; fpsN++;
  }
  if (now - lastPanel > 33) { panel(P.state); lastPanel = now; }
  if (now - fpsT0 >= 1000) { P.fps = fpsN * 1000 / (now - fpsT0); fpsN = 0; fpsT0 = now; $("fps").textContent = P.fps.toFixed(0); }
  requestAnimationFrame(frame);
}

// ------------------------------------------------------------------ guiding with the mouse (simulation only)
function pointerWorld(ev) {
  const r = ws.getBoundingClientRect();
  return toWorld((ev.clientX - r.left) * ws.width / r.width, (ev.clientY - r.top) * ws.height / r.height);
}
let heartbeat = null;
ws.addEventListener("pointerdown", (ev) => {
  if (!P.config || P.config.plant !== "fmu" || ev.button !== 0 || !may("operator")) return;
  ws.setPointerCapture(ev.pointerId);
  const [x, y] = pointerWorld(ev); P.drag = { x, y };
  send({ type: "hand", x, y, engaged: true });
  heartbeat = setInterval(() => { if (P.drag) send({ type: "hand", x: P.drag.x, y: P.drag.y, engaged: true }); }, 40);
});
ws.addEventListener("pointermove", (ev) => {
  if (!P.drag) return;
  const [x, y] = pointerWorld(ev); P.drag = { x, y };
  send({ type: "hand", x, y, engaged: true });
});
function release() {
  if (!P.drag) return;
  send({ type: "hand", x: P.drag.x, y: P.drag.y, engaged: false });
  P.drag = null; clearInterval(heartbeat); heartbeat = null;
}
ws.addEventListener("pointerup", release);
ws.addEventListener("pointercancel", release);
window.addEventListener("blur", release);

// ------------------------------------------------------------------ controls
$("stop").addEventListener("click", () => send({ type: "stop" }));
window.addEventListener("keydown", (ev) => { if (ev.key === "Escape") send({ type: "stop" }); }); // Esc: stop, too
$("teach-start").addEventListener("click", () => {
  const name = $("teach-name").value.trim();
  if (!/^[A-Za-z0-9_-]{1,64}$/.test(name)) { $("teach-state").textContent = "name: letters, digits, _ and - only"; return; }
  send({ type: "teach", action: "start", name });
});
$("teach-stop").addEventListener("click", () => send({ type: "teach", action: "stop", name: $("teach-name").value.trim() || "path" }));
$("sup-on").addEventListener("click", () => send({ type: "supervisor", on: true }));
$("sup-off").addEventListener("click", () => send({ type: "supervisor", on: false }));
function replayHold(ev) {
  const name = $("paths").value, speed = Math.min(4, Math.max(0.1, parseFloat($("speed").value) || 1));
  if (!name) { $("replay-state").textContent = "no taught path yet"; return; }
  if (ev.pointerId !== undefined) $("replay").setPointerCapture(ev.pointerId);
  const req = { type: "replay", name, speed };
  send(req); clearInterval(P.replayTimer);
  P.replayTimer = setInterval(() => send(req), 50); // hold-to-run: repeated while the button is held
}
function replayRelease(ev) {
  if (P.replayTimer === null) return;
  P.releasedBy = ev && ev.type; // for tests and scripts: what let go of the button
  clearInterval(P.replayTimer); P.replayTimer = null; send({ type: "release" });
}
$("replay").addEventListener("pointerdown", replayHold);
$("replay").addEventListener("pointerup", replayRelease);
$("replay").addEventListener("pointercancel", replayRelease);
window.addEventListener("blur", replayRelease);

connect();
requestAnimationFrame(frame);
