// swarmctl map: draws the frames the server pushes over one WebSocket and sends the
// operator's commands back. No library, no asset from the internet: the page works on a
// field laptop without a network beyond the ground station.
"use strict";

const PALETTE = ["#4e9cff", "#ffb347", "#7bd88f", "#ff6b9a", "#c49bff", "#5fd3d3",
  "#f5e05a", "#ff8a5c", "#9fb4c8", "#d49a6a"];
const DETECTION_FADE_S = 120;
const TRAIL_SAMPLE_S = 1.0;
const TABLE_ROWS = 200;
const MAX_FPS = 30;
// ?still: no motion drawn between server frames, one drawing per frame (pictures, slow machines)
const STILL = new URLSearchParams(location.search).has("still");
const MAX_TILES = 300;

const $ = (id) => document.getElementById(id);
const canvas = $("map");
const ctx = canvas.getContext("2d");

const state = {
  info: null, frame: null, prev: null, frameAt: 0, prevAt: 0,
  view: null,               // {scale px/m, ox, oy}: screen = (x * scale + ox, oy - y * scale)
  trails: new Map(),        // id -> [[t, x, y], ...]
  selected: null, channel: null, picking: null, nextId: 1,
  pending: new Map(), ws: null, fps: 0, rendered: 0, dirty: true, lastDraw: -Infinity, received: 0, tiles: new Map(), cost: {},
};

function colour(channel) { return PALETTE[((channel % PALETTE.length) + PALETTE.length) % PALETTE.length]; }
function fmt(v, d = 1) { return v === null || v === undefined ? "-" : Number(v).toFixed(d); }
function esc(s) { return String(s).replace(/[&<>"]/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;" }[c])); }

// --- view transform -----------------------------------------------------------------------
function fit() {
  state.dirty = true;
  const [x0, y0, x1, y1] = state.info.field;
  const w = canvas.clientWidth, h = canvas.clientHeight, pad = 30;
  const scale = Math.min((w - 2 * pad) / (x1 - x0), (h - 2 * pad) / (y1 - y0));
  state.view = { scale, ox: w / 2 - scale * (x0 + x1) / 2, oy: h / 2 + scale * (y0 + y1) / 2 };
}
function toScreen(x, y) { const v = state.view; return [x * v.scale + v.ox, v.oy - y * v.scale]; }
function toWorld(px, py) { const v = state.view; return [(px - v.ox) / v.scale, (v.oy - py) / v.scale]; }

function resize() {
  const dpr = window.devicePixelRatio || 1;
  canvas.width = Math.round(canvas.clientWidth * dpr);
  canvas.height = Math.round(canvas.clientHeight * dpr);
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  state.dirty = true;
  if (state.info && !state.view) fit();
}

// --- positions between two frames (drawn smoothly at the display's rate) ---------------------
function positions() {
  const f = state.frame, out = new Map();
  if (!f) return out;
  const period = 1 / state.info.rate_hz;
  const a = STILL ? 1 : Math.min(1, Math.max(0, (performance.now() / 1000 - state.frameAt) / period));
  const before = new Map();
  if (state.prev) for (const d of state.prev.drones) before.set(d.id, d);
  for (const d of f.drones) {
    const p = before.get(d.id);
    if (p && p.x !== null && d.x !== null && d.status !== "lost") {
      out.set(d.id, [p.x + (d.x - p.x) * a, p.y + (d.y - p.y) * a]);
    } else out.set(d.id, [d.x, d.y]);
  }
  return out;
}

// --- drawing --------------------------------------------------------------------------------
function niceStep(metres) {
  const p = Math.pow(10, Math.floor(Math.log10(metres)));
  for (const m of [1, 2, 5, 10]) if (m * p >= metres) return m * p;
  return 10 * p;
}

function drawGrid(w, h) {
  const step = niceStep(70 / state.view.scale);
  const [wx0, wy1] = toWorld(0, 0), [wx1, wy0] = toWorld(w, h);
  ctx.strokeStyle = "#22272e"; ctx.lineWidth = 1; ctx.beginPath();
  for (let x = Math.ceil(wx0 / step) * step; x <= wx1; x += step) { const [px] = toScreen(x, 0); ctx.moveTo(px, 0); ctx.lineTo(px, h); }
  for (let y = Math.ceil(wy0 / step) * step; y <= wy1; y += step) { const [, py] = toScreen(0, y); ctx.moveTo(0, py); ctx.lineTo(w, py); }
  ctx.stroke();
}

function drawTiles(w, h) {
  const info = state.info;
  if (!info.tile_url || !info.origin) return false;
  const [lat0, lon0] = info.origin, R = 6378137, rad = Math.PI / 180;
  const toLatLon = (x, y) => [lat0 + y / R / rad, lon0 + x / (R * Math.cos(lat0 * rad)) / rad];
  const toEnu = (lat, lon) => [(lon - lon0) * rad * R * Math.cos(lat0 * rad), (lat - lat0) * rad * R];
  const mpp = 1 / state.view.scale;
  const z = Math.max(0, Math.min(19, Math.round(Math.log2(156543.03 * Math.cos(lat0 * rad) / mpp))));
  const n = Math.pow(2, z);
  const tileX = (lon) => Math.floor((lon + 180) / 360 * n);
  const tileY = (lat) => Math.floor((1 - Math.log(Math.tan(lat * rad) + 1 / Math.cos(lat * rad)) / Math.PI) / 2 * n);
  const lonOf = (tx) => tx / n * 360 - 180;
  const latOf = (ty) => Math.atan(Math.sinh(Math.PI * (1 - 2 * ty / n))) / rad;
  const [la1, lo0] = toLatLon(...toWorld(0, 0)), [la0, lo1] = toLatLon(...toWorld(w, h));
  const x0 = tileX(lo0), x1 = tileX(lo1), y0 = tileY(la1), y1 = tileY(la0);
  if ((x1 - x0 + 1) * (y1 - y0 + 1) > 80) return false;
  let drawn = 0;
  for (let tx = x0; tx <= x1; tx++) for (let ty = y0; ty <= y1; ty++) {
    const url = info.tile_url.replace("{z}", z).replace("{x}", tx).replace("{y}", ty);
    let img = state.tiles.get(url);
    if (img) state.tiles.delete(url);  // re-inserted: the map keeps the most recently used
    else { img = new Image(); img.onload = () => { state.dirty = true; }; img.src = url; }
    state.tiles.set(url, img);
    while (state.tiles.size > MAX_TILES) state.tiles.delete(state.tiles.keys().next().value);
    if (!img.complete || !img.naturalWidth) continue;
    drawn++;
    const [ax, ay] = toScreen(...toEnu(latOf(ty), lonOf(tx)));
    const [bx, by] = toScreen(...toEnu(latOf(ty + 1), lonOf(tx + 1)));
    ctx.drawImage(img, ax, ay, bx - ax, by - ay);
  }
  return drawn > 0;  // none (yet, or no network to the tiles): the grid instead
}

function drawScaleBar(h) {
  const metres = niceStep(120 / state.view.scale), px = metres * state.view.scale;
  ctx.strokeStyle = "#ddd"; ctx.fillStyle = "#ddd"; ctx.lineWidth = 2; ctx.beginPath();
  ctx.moveTo(12, h - 14); ctx.lineTo(12 + px, h - 14); ctx.moveTo(12, h - 19); ctx.lineTo(12, h - 9);
  ctx.moveTo(12 + px, h - 19); ctx.lineTo(12 + px, h - 9); ctx.stroke();
  ctx.font = "12px system-ui"; ctx.fillText(metres >= 1000 ? `${metres / 1000} km` : `${metres} m`, 16 + px, h - 10);
}

function draw() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  ctx.fillStyle = "#15181c"; ctx.fillRect(0, 0, w, h);
  if (!state.info || !state.view) return;
  if (!drawTiles(w, h)) drawGrid(w, h);
  const info = state.info, f = state.frame, s = state.view.scale;
  // geofence
  const [x0, y0, x1, y1] = info.field, [ax, ay] = toScreen(x0, y1), [bx, by] = toScreen(x1, y0);
  ctx.setLineDash([6, 4]); ctx.strokeStyle = "#c0504d"; ctx.lineWidth = 1.5; ctx.strokeRect(ax, ay, bx - ax, by - ay); ctx.setLineDash([]);
  if (f) {
    const pos = positions(), drones = f.drones;
    // trails, one path per network colour
    const byColour = new Map();
    for (const d of drones) {
      const trail = state.trails.get(d.id);
      if (!trail || trail.length < 2) continue;
      const c = d.status === "lost" ? "#555" : colour(d.ch);
      if (!byColour.has(c)) byColour.set(c, []);
      byColour.get(c).push(trail);
    }
    ctx.lineWidth = 1; ctx.globalAlpha = 0.45;
    for (const [c, trails] of byColour) {
      ctx.strokeStyle = c; ctx.beginPath();
      for (const t of trails) { let [px, py] = toScreen(t[0][1], t[0][2]); ctx.moveTo(px, py); for (let i = 1; i < t.length; i++) { [px, py] = toScreen(t[i][1], t[i][2]); ctx.lineTo(px, py); } }
      ctx.stroke();
    }
    // links within R_comm
    ctx.globalAlpha = 0.35; ctx.strokeStyle = "#8fa3b8"; ctx.beginPath();
    const L = f.links;
    for (let k = 0; k + 1 < L.length; k += 2) {
      const p = pos.get(drones[L[k]].id), q = pos.get(drones[L[k + 1]].id);
      const [px, py] = toScreen(p[0], p[1]), [qx, qy] = toScreen(q[0], q[1]);
      ctx.moveTo(px, py); ctx.lineTo(qx, qy);
    }
    ctx.stroke();
    // circle centres and orbits
    const r = (info.circle_radius_m || 0) * s;
    ctx.globalAlpha = 0.5; ctx.lineWidth = 1;
    for (const [c, list] of groupBy(drones.filter((d) => d.net && d.status !== "lost" && d.cx !== null), (d) => colour(d.ch))) {
      ctx.strokeStyle = c; ctx.beginPath();
      if (r > 0) for (const d of list) { const [cx, cy] = toScreen(d.cx, d.cy); ctx.moveTo(cx + r, cy); ctx.arc(cx, cy, r, 0, 2 * Math.PI); }
      ctx.stroke();
      ctx.fillStyle = c; ctx.beginPath();
      for (const d of list) { const [cx, cy] = toScreen(d.cx, d.cy); ctx.rect(cx - 1, cy - 1, 2, 2); }
      ctx.fill();
    }
    ctx.globalAlpha = 1;
    // detections, fading
    for (const e of f.detections) {
      const age = Math.max(0, f.now - e.t);
      if (age > DETECTION_FADE_S || e.x === null) continue;
      ctx.globalAlpha = 1 - age / DETECTION_FADE_S; ctx.strokeStyle = "#ff4d4d"; ctx.lineWidth = 2;
      const [px, py] = toScreen(e.x, e.y); ctx.beginPath();
      ctx.moveTo(px - 5, py - 5); ctx.lineTo(px + 5, py + 5); ctx.moveTo(px + 5, py - 5); ctx.lineTo(px - 5, py + 5); ctx.stroke();
    }
    ctx.globalAlpha = 1;
    // relocation targets of roots
    for (const n of f.networks) {
      if (!n.target || n.root === null) continue;
      const root = pos.get(n.root);
      if (!root) continue;
      const [px, py] = toScreen(root[0], root[1]), [tx, ty] = toScreen(n.target[0], n.target[1]);
      ctx.strokeStyle = colour(n.channel); ctx.setLineDash([4, 4]); ctx.beginPath(); ctx.moveTo(px, py); ctx.lineTo(tx, ty); ctx.stroke(); ctx.setLineDash([]);
      ctx.beginPath(); ctx.arc(tx, ty, 6, 0, 2 * Math.PI); ctx.moveTo(tx - 9, ty); ctx.lineTo(tx + 9, ty); ctx.moveTo(tx, ty - 9); ctx.lineTo(tx, ty + 9); ctx.stroke();
    }
    // drones: a triangle along the velocity; roots ringed; stale and lost ones set apart
    const labels = s * 60 > 40 || drones.length <= 60;
    ctx.font = "11px system-ui";
    for (const d of drones) {
      const p = pos.get(d.id);
      if (!p || p[0] === null) continue;
      const [px, py] = toScreen(p[0], p[1]);
      const c = d.status === "lost" ? "#666" : colour(d.ch);
      const speed = Math.hypot(d.vx || 0, d.vy || 0);
      const a = speed > 0.2 ? Math.atan2(-(d.vy || 0), d.vx || 0) : -Math.PI / 2;
      ctx.save(); ctx.translate(px, py); ctx.rotate(a); ctx.beginPath();
      ctx.moveTo(7, 0); ctx.lineTo(-5, 4.5); ctx.lineTo(-3, 0); ctx.lineTo(-5, -4.5); ctx.closePath();
      if (d.status === "lost") { ctx.strokeStyle = c; ctx.lineWidth = 1.5; ctx.stroke(); } else { ctx.fillStyle = c; ctx.fill(); }
      if (d.status === "stale") { ctx.strokeStyle = "#f0b35a"; ctx.lineWidth = 1.5; ctx.stroke(); }
      ctx.restore();
      if (d.role === "root" && d.status !== "lost") { ctx.strokeStyle = "#fff"; ctx.lineWidth = 1.5; ctx.beginPath(); ctx.arc(px, py, 10, 0, 2 * Math.PI); ctx.stroke(); }
      if (d.id === state.selected) { ctx.strokeStyle = "#fff"; ctx.setLineDash([2, 2]); ctx.beginPath(); ctx.arc(px, py, 14, 0, 2 * Math.PI); ctx.stroke(); ctx.setLineDash([]); }
      if (labels) { ctx.fillStyle = "#cfd6dd"; ctx.fillText(d.role === "root" ? `${d.id} root` : String(d.id), px + 9, py - 7); }
    }
  }
  drawScaleBar(h);
}

function groupBy(items, key) {
  const m = new Map();
  for (const it of items) { const k = key(it); if (!m.has(k)) m.set(k, []); m.get(k).push(it); }
  return m;
}

function timed(name, fn) {
  const t = performance.now();
  fn();
  const ms = performance.now() - t, c = state.cost[name] || (state.cost[name] = { n: 0, ms: 0 });
  c.n++; c.ms += ms;
}

// Drawn only when something changed (a frame, the view) or drones are moving between two
// frames, and at most MAX_FPS times a second: the map often shares its machine with the
// fleet it shows (the demo), and a busy core there starves the drones' setpoints.
function loop(now) {
  requestAnimationFrame(loop);
  const moving = !STILL && state.frame && performance.now() / 1000 - state.frameAt < 1 / state.info.rate_hz;
  if (!(state.dirty || moving) || now - state.lastDraw < 1000 / MAX_FPS - 2) return;
  state.lastDraw = now; state.dirty = false;
  timed("draw", draw);
  state.rendered++;
  const st = state.fpsWindow || (state.fpsWindow = { t: now, n: 0 });
  st.n++;
  if (now - st.t >= 1000) { state.fps = (st.n * 1000) / (now - st.t); st.t = now; st.n = 0; }
}

// --- frames from the server -------------------------------------------------------------------
function onFrame(f) {
  const nowS = performance.now() / 1000;
  state.received++;
  const replay = f.replay;
  // a jump in time (a seek, or a replay restarted): no trail or motion across it
  const jumped = state.frame && (f.t < state.frame.t || state.jump ||
    Math.abs(f.t - state.frame.t) > Math.max(3, 3 * (replay ? replay.speed : 1) / state.info.rate_hz));
  state.jump = false;
  state.prev = jumped ? null : state.frame; state.prevAt = state.frameAt;
  state.frame = f; state.frameAt = nowS; state.dirty = true;
  if (jumped) state.trails.clear();
  const keep = state.info.trail_s;
  for (const d of f.drones) {
    if (d.x === null) continue;
    let t = state.trails.get(d.id);
    if (!t) { t = []; state.trails.set(d.id, t); }
    if (!t.length || f.t - t[t.length - 1][0] >= TRAIL_SAMPLE_S) t.push([f.t, d.x, d.y]);
    while (t.length && f.t - t[0][0] > keep) t.shift();
  }
  if (replay) showReplay(replay);
  $("clock").textContent = replay ? "" : `t ${new Date(f.t * 1000).toISOString().slice(11, 19)} UTC`;
  if (jumped || !state.tablesAt || nowS - state.tablesAt > 0.45) { state.tablesAt = nowS; timed("tables", () => tables(f)); }
}

function tables(f) {
  const nets = $("networks").tBodies[0];
  nets.innerHTML = f.networks.map((n) => `<tr data-channel="${n.channel}" class="${n.channel === state.channel ? "chosen" : ""}">` +
    `<td><span class="swatch"></span></td><td>${n.channel}</td><td>${n.root ?? "-"}</td>` +
    `<td>${n.size}</td><td class="${n.connected ? "yes" : "no"}">${n.connected ? "yes" : "NO"}</td></tr>`).join("");
  for (const tr of nets.rows) tr.querySelector(".swatch").style.background = colour(Number(tr.dataset.channel));
  const channels = f.networks.map((n) => n.channel);
  if (state.channel === null || !channels.includes(state.channel)) state.channel = channels.length ? channels[0] : null;
  fillSelect($("cmd-channel"), channels, state.channel);
  fillSelect($("merge-into"), channels.filter((c) => c !== state.channel), null);
  // at most TABLE_ROWS rows: drones that need a look (lost, stale, flagged) first
  const rank = (d) => (d.status === "lost" ? 0 : d.status === "stale" ? 1 : d.flags.length ? 2 : 3);
  const rows = f.drones.length <= TABLE_ROWS ? f.drones
    : f.drones.slice().sort((a, b) => rank(a) - rank(b) || a.id - b.id).slice(0, TABLE_ROWS);
  $("drone-count").textContent = rows.length < f.drones.length
    ? `(${f.drones.length}; ${rows.length} listed, those that need a look first)` : `(${f.drones.length})`;
  $("link-count").textContent = f.link_count > f.links.length / 2
    ? `${f.link_count} links (${f.links.length / 2} drawn: spanning + nearest)` : `${f.link_count} links`;
  $("drones").tBodies[0].innerHTML = rows.map((d) => `<tr data-id="${d.id}" class="${d.status}">` +
    `<td>${d.id}</td><td>${d.ch}</td><td title="${esc(d.why || "")}">${esc(d.phase)}</td><td>${esc(d.mode)}</td><td>${d.batt === null ? "-" : Math.round(d.batt * 100) + "%"}</td>` +
    `<td>${fmt(d.age)}</td><td class="x">${fmt(d.x)}</td><td class="y">${fmt(d.y)}</td><td>${d.status}${d.flags.length ? " " + esc(d.flags.join(",")) : ""}</td></tr>`).join("");
  $("log").innerHTML = f.log.slice().reverse().map((l) => `<li class="${l.ok ? "" : "refused"}">${esc(l.text)}</li>`).join("");
  showSelected();
}

function fillSelect(sel, values, chosen) {
  const want = values.join(",");
  if (sel.dataset.values === want) return;
  const keep = chosen !== null ? chosen : Number(sel.value);
  sel.innerHTML = values.map((v) => `<option value="${v}">${v}</option>`).join("");
  sel.dataset.values = want;
  if (values.includes(keep)) sel.value = String(keep);
}

function showSelected() {
  const f = state.frame, el = $("selected");
  const d = f && f.drones.find((x) => x.id === state.selected);
  if (!d) { el.textContent = "click a drone on the map"; el.dataset.id = ""; return; }
  el.dataset.id = d.id;
  el.innerHTML = `drone <b>${d.id}</b> (${d.role}, channel ${d.ch}) ${esc(d.phase)} · ${esc(d.mode)} · ${d.status}<br>` +
    `position (${fmt(d.x)}, ${fmt(d.y)}) m, altitude ${fmt(d.alt)} m, speed ${fmt(Math.hypot(d.vx || 0, d.vy || 0))} m/s<br>` +
    `centre (${fmt(d.cx)}, ${fmt(d.cy)}) · battery ${d.batt === null ? "unknown" : Math.round(d.batt * 100) + "%"} · heard ${fmt(d.age)} s ago` +
    (d.flags.length ? `<br>flags ${esc(d.flags.join(", "))}` : "") +
    (d.why ? `<br>hands off: ${esc(d.why)} (resume takes it back)` : "");
}

function showReplay(r) {
  $("play").textContent = r.playing ? "pause" : "play";
  const seek = $("seek");
  seek.max = String(r.duration);
  if (!state.dragging) seek.value = String(r.t);
  $("replay-time").textContent = `${fmt(r.t)} / ${fmt(r.duration)} s`;
}

// --- talking to the server --------------------------------------------------------------------
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  state.ws = ws;
  ws.onopen = () => { $("conn").textContent = "connected"; $("conn").className = "ok"; };
  ws.onclose = () => {
    $("conn").textContent = "offline: reconnecting"; $("conn").className = "bad";
    for (const [, p] of state.pending) p.done({ ok: false, error: "connection to the server lost; the command's outcome is unknown" });
    state.pending.clear();
    setTimeout(connect, 2000);
  };
  ws.onmessage = (ev) => {
    let msg;
    timed("parse", () => { msg = JSON.parse(ev.data); });
    if (msg.type === "info") onInfo(msg);
    else if (msg.type === "frame") timed("frame", () => onFrame(msg));
    else if (msg.type === "reply") { const p = state.pending.get(msg.id); if (p) { state.pending.delete(msg.id); p.done(msg); } }
  };
}

function onInfo(info) {
  const first = !state.info;
  state.info = info;
  $("title").textContent = `${info.title} · ${info.mode}`;
  $("replay").hidden = info.mode !== "replay";
  $("readonly").hidden = !info.read_only;
  $("readonly").textContent = info.read_only ? `read-only: ${info.read_only}` : "";
  $("command-controls").hidden = !!info.read_only;
  $("token-label").hidden = !info.token_required;
  $("attribution").textContent = info.tile_url ? info.tile_attribution : "";
  if (first) { resize(); fit(); }
}

function request(body) {
  return new Promise((resolve) => {
    const ws = state.ws;
    if (!ws || ws.readyState !== WebSocket.OPEN) { resolve({ ok: false, error: "not connected to the server" }); return; }
    const id = state.nextId++;
    state.pending.set(id, { done: resolve });
    ws.send(JSON.stringify({ ...body, id, token: $("token").value }));
  });
}

function reply(what, r) {
  const li = document.createElement("li");
  li.className = r.ok ? "ok" : "refused";
  const acks = (r.acks || []).map(([n, ok, why]) => `\n  drone ${n}: ${ok ? "ok" : "REFUSED"}${why ? " " + why : ""}`).join("");
  li.textContent = `${what}: ${r.ok ? "ok" : "REFUSED"}${r.error ? " " + r.error : ""}${r.detail ? " " + r.detail : ""}${acks}`;
  $("replies").prepend(li);
  while ($("replies").children.length > 20) $("replies").lastChild.remove();
}

function confirmThen(text, body, what) {
  $("confirm-text").textContent = text;
  $("confirm").hidden = false;
  $("confirm-yes").onclick = async () => {
    $("confirm").hidden = true;
    const li = document.createElement("li"); li.className = "waiting";
    li.textContent = `${what}: sent, waiting for the drones…`; $("replies").prepend(li);
    const r = await request(body);
    li.remove(); reply(what, r);
  };
  $("confirm-no").onclick = () => { $("confirm").hidden = true; };
}

function pick(kind, hint) {
  state.picking = kind;
  canvas.classList.add("picking");
  $("hint").textContent = hint + " (Esc: cancel)"; $("hint").hidden = false;
}
function endPick() { state.picking = null; canvas.classList.remove("picking"); $("hint").hidden = true; }

function onMapClick(px, py) {
  const [x, y] = toWorld(px, py), ch = state.channel;
  if (state.picking === "relocate") {
    endPick();
    confirmThen(`Relocate network ${ch} to (${x.toFixed(0)}, ${y.toFixed(0)}) m?`, { op: "relocate", channel: ch, x, y }, `relocate ${ch}`);
    return;
  }
  if (state.picking === "split") {
    endPick();
    const count = Number($("split-count").value);
    confirmThen(`Split ${count} drones off network ${ch} toward (${x.toFixed(0)}, ${y.toFixed(0)}) m?`, { op: "split", channel: ch, x, y, count }, `split ${ch}`);
    return;
  }
  // select the nearest drone within 12 px
  let best = null, bestD = 12;
  const pos = positions();
  for (const d of (state.frame ? state.frame.drones : [])) {
    const p = pos.get(d.id); if (!p || p[0] === null) continue;
    const [sx, sy] = toScreen(p[0], p[1]), dist = Math.hypot(sx - px, sy - py);
    if (dist < bestD) { best = d.id; bestD = dist; }
  }
  state.selected = best;
  state.dirty = true;
  showSelected();
}

// --- input ------------------------------------------------------------------------------------
let drag = null;
canvas.addEventListener("mousedown", (e) => { drag = { x: e.offsetX, y: e.offsetY, moved: false }; });
canvas.addEventListener("mousemove", (e) => {
  if (!drag || !state.view) return;
  const dx = e.offsetX - drag.x, dy = e.offsetY - drag.y;
  if (Math.abs(dx) + Math.abs(dy) > 3) drag.moved = true;
  if (drag.moved) { state.view.ox += dx; state.view.oy += dy; drag.x = e.offsetX; drag.y = e.offsetY; state.dirty = true; }
});
canvas.addEventListener("mouseup", (e) => { if (drag && !drag.moved && state.view) onMapClick(e.offsetX, e.offsetY); drag = null; });
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  if (!state.view) return;
  const k = Math.exp(-e.deltaY * 0.0015), v = state.view;
  v.ox = e.offsetX - (e.offsetX - v.ox) * k; v.oy = e.offsetY - (e.offsetY - v.oy) * k; v.scale *= k; state.dirty = true;
}, { passive: false });
canvas.addEventListener("dblclick", () => { if (state.info) fit(); });
window.addEventListener("keydown", (e) => { if (e.key === "Escape") { endPick(); $("confirm").hidden = true; } });
window.addEventListener("resize", resize);

$("networks").addEventListener("click", (e) => {
  const tr = e.target.closest("tr[data-channel]");
  if (tr) { state.channel = Number(tr.dataset.channel); $("cmd-channel").value = tr.dataset.channel; if (state.frame) tables(state.frame); }
});
$("cmd-channel").addEventListener("change", (e) => { state.channel = Number(e.target.value); if (state.frame) tables(state.frame); });
$("relocate").addEventListener("click", () => { if (state.channel !== null) pick("relocate", `click where network ${state.channel} goes`); });
$("split").addEventListener("click", () => { if (state.channel !== null) pick("split", `click the new site for drones of network ${state.channel}`); });
$("merge").addEventListener("click", () => {
  const dst = Number($("merge-into").value), src = state.channel;
  if (src === null || $("merge-into").value === "") return;
  confirmThen(`Merge network ${src} into network ${dst}?`, { op: "merge", src, dst }, `merge ${src} into ${dst}`);
});
for (const b of document.querySelectorAll("button.fly")) {
  b.addEventListener("click", () => {
    const all = $("fly-scope").value === "all", action = b.dataset.action;
    if (!all && state.channel === null) return;
    const who = all ? "every drone" : `every drone of network ${state.channel}`;
    confirmThen(`${b.textContent.toUpperCase()}: ${who}?`, { op: "fly", action, channel: all ? null : state.channel }, `${action} ${all ? "all" : state.channel}`);
  });
}
$("token-form").addEventListener("submit", (e) => e.preventDefault());
// the address `swarmctl gcs web` prints carries the token in its fragment (never sent to
// the server): taken into the field, then dropped from the address bar
{
  const given = new URLSearchParams(location.hash.slice(1)).get("token");
  if (given) {
    $("token").value = given;
    history.replaceState(null, "", location.pathname + location.search);
  }
}
$("play").addEventListener("click", () => request({ op: state.frame && state.frame.replay && state.frame.replay.playing ? "pause" : "play" }));
$("speed").addEventListener("change", (e) => request({ op: "speed", value: Number(e.target.value) }));
$("seek").addEventListener("input", () => { state.dragging = true; });
$("seek").addEventListener("change", (e) => { state.dragging = false; state.jump = true; request({ op: "seek", t: Number(e.target.value) }); });
$("seek-go").addEventListener("click", () => { state.jump = true; request({ op: "seek", t: Number($("seek-to").value) }); });

// for tests and benchmarks: what is drawn where, and how fast
window.swarmMap = {
  toScreen: (x, y) => { const r = canvas.getBoundingClientRect(), [px, py] = toScreen(x, y); return [r.left + px, r.top + py]; },
  frame: () => state.frame,
  stats: () => ({ fps: state.fps, rendered: state.rendered, received: state.received, cost: state.cost }),
};

resize();
connect();
requestAnimationFrame(loop);
