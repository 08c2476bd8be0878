// gcs-web page: glue between the server's WebSocket feed (gcs_tools/web/model.py defines the
// snapshot and update messages) and two shipped libraries: three.js draws the 3-D scene, uPlot
// the time plots. Frames: the server sends ENU metres around each vehicle's home (x east,
// y north, z up) plus the home's offset in the fleet; three.js gets them as they are, with z up.
// Nothing here computes more than that glue (no charting, no 3-D math beyond the pose's Euler
// angles). window.gcs exposes the drawn state to the end-to-end tests.
import * as THREE from "three";
import { OrbitControls } from "three/addons/controls/OrbitControls.js";

const COLORS = ["#4ea3ff", "#3fb950", "#ff7b72", "#d2a8ff", "#ffa657", "#79c0ff"];
const MAX_PATH = 40000;          // points kept in each path line
const $ = (id) => document.getElementById(id);

// ---- data ---------------------------------------------------------------------------------
/** One vehicle's data as received: rows (arrays in `columns` order), plans, texts, status. */
class Track {
  constructor(snap) {
    this.key = snap.key;
    this.columns = snap.columns;
    this.col = Object.fromEntries(this.columns.map((c, i) => [c, i]));
    this.rows = [];
    this.plans = [];
    this.texts = [];
    this.status = snap.status || {};
    this.events = snap.events || null;   // replay only: [{t, mode, armed}]
    this.add(snap);
  }
  add(u) {
    for (const r of u.rows || []) this.rows.push(r);
    for (const p of u.plans || []) this.plans.push(p);
    for (const t of u.texts || []) {
      const last = this.texts[this.texts.length - 1];
      if (last && last.t === t.t && t.text.startsWith(last.text)) this.texts[this.texts.length - 1] = t; // a joined chunk
      else this.texts.push(t);
    }
    if (u.status) this.status = u.status;
  }
  /** index one past the last row with t <= T (all rows when T is Infinity) */
  upto(T) {
    if (T === Infinity) return this.rows.length;
    let lo = 0, hi = this.rows.length;
    while (lo < hi) { const mid = (lo + hi) >> 1; if (this.rows[mid][0] <= T) lo = mid + 1; else hi = mid; }
    return lo;
  }
  planAt(T) {
    for (let i = this.plans.length - 1; i >= 0; i--) if (this.plans[i].t <= T) return this.plans[i];
    return null;
  }
  statusAt(T) {
    if (!this.events || T === Infinity) return this.status;
    let ev = null;
    for (const e of this.events) { if (e.t !== null && e.t <= T) ev = e; else if (e.t !== null) break; }
    return Object.assign({}, this.status, ev ? { mode: ev.mode, armed: ev.armed } : { mode: "-", armed: false });
  }
  tRange() {
    return this.rows.length ? [this.rows[0][0], this.rows[this.rows.length - 1][0]] : null;
  }
}

const app = {
  live: {},              // key -> Track (WebSocket)
  replay: null,          // {name, vehicles: key -> Track}
  view: "live",          // "live" | "replay"
  cursor: Infinity,      // replay time (vehicle s)
  selected: null,
  wsMessages: 0,
  wsOpen: false,
  lastResult: null,
  dirty: true,
  playing: false,
};

function tracks() { return app.view === "replay" && app.replay ? app.replay.vehicles : app.live; }
function selectedTrack() { const t = tracks(); return t[app.selected] || Object.values(t)[0] || null; }
function cursorT() { return app.view === "replay" ? app.cursor : Infinity; }

// ---- 3-D scene (three.js) -------------------------------------------------------------------
const scene3 = { renderer: null, scene: null, camera: null, controls: null, groups: {} };

function initScene() {
  const box = $("scene");
  const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
  renderer.setPixelRatio(window.devicePixelRatio || 1);
  renderer.setSize(box.clientWidth, box.clientHeight);
  box.appendChild(renderer.domElement);
  const scene = new THREE.Scene();
  scene.background = new THREE.Color("#0b0f14");
  const camera = new THREE.PerspectiveCamera(50, box.clientWidth / Math.max(1, box.clientHeight), 0.01, 500);
  camera.up.set(0, 0, 1);
  camera.position.set(-1.8, -2.4, 2.4);
  const controls = new OrbitControls(camera, renderer.domElement);
  controls.target.set(0, 0, 1.2);
  controls.update();
  const grid = new THREE.GridHelper(10, 20, 0x3a4756, 0x222a33);
  grid.rotation.x = Math.PI / 2;          // GridHelper lies in x-z: turn it into the ground (x-y)
  scene.add(grid);
  scene.add(new THREE.AxesHelper(0.5));   // x east red, y north green, z up blue
  scene.add(new THREE.AmbientLight(0xffffff, 0.8));
  const sun = new THREE.DirectionalLight(0xffffff, 1.2);
  sun.position.set(3, -2, 6);
  scene.add(sun);
  Object.assign(scene3, { renderer, scene, camera, controls });
  new ResizeObserver(() => {
    renderer.setSize(box.clientWidth, box.clientHeight);
    camera.aspect = box.clientWidth / Math.max(1, box.clientHeight);
    camera.updateProjectionMatrix();
    app.dirty = true;
  }).observe(box);
  controls.addEventListener("change", () => { app.dirty = true; });
}

function lineObject(color, maxPoints, dashed, opacity = 1.0) {
  const geom = new THREE.BufferGeometry();
  geom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(maxPoints * 3), 3));
  geom.setDrawRange(0, 0);
  const look = { color, transparent: opacity < 1, opacity };
  const mat = dashed ? new THREE.LineDashedMaterial({ ...look, dashSize: 0.06, gapSize: 0.04 })
                     : new THREE.LineBasicMaterial(look);
  return new THREE.Line(geom, mat);
}

function pointsObject(color, maxPoints, size) {
  const geom = new THREE.BufferGeometry();
  geom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(maxPoints * 3), 3));
  geom.setDrawRange(0, 0);
  return new THREE.Points(geom, new THREE.PointsMaterial({ color, size, sizeAttenuation: false }));
}

function quadModel(color) {
  const g = new THREE.Group();
  const arm = new THREE.MeshStandardMaterial({ color: 0xcfd6de });
  for (const a of [Math.PI / 4, -Math.PI / 4]) {
    const b = new THREE.Mesh(new THREE.BoxGeometry(0.36, 0.025, 0.02), arm);
    b.rotation.z = a;
    g.add(b);
  }
  const rotorMat = new THREE.MeshStandardMaterial({ color, transparent: true, opacity: 0.8 });
  for (const [x, y] of [[1, 1], [1, -1], [-1, 1], [-1, -1]]) {
    const r = new THREE.Mesh(new THREE.CylinderGeometry(0.06, 0.06, 0.01, 20), rotorMat);
    r.rotation.x = Math.PI / 2;           // cylinders stand on y: lay the discs flat (z up)
    r.position.set(0.127 * x, 0.127 * y, 0.015);
    g.add(r);
  }
  const nose = new THREE.Mesh(new THREE.ConeGeometry(0.025, 0.09, 12), new THREE.MeshStandardMaterial({ color: 0xff5555 }));
  nose.rotation.z = -Math.PI / 2;         // cone points along +x: the body's forward axis
  nose.position.set(0.12, 0, 0);
  g.add(nose);
  return g;
}

function vehicleGroup(key, index) {
  if (scene3.groups[key]) return scene3.groups[key];
  const color = COLORS[index % COLORS.length];
  const group = new THREE.Group();
  const o = {
    group, color,
    flown: lineObject(color, MAX_PATH, false),
    ref: lineObject(0xe0e0e0, MAX_PATH, true),
    mission: lineObject(0x9a7bff, 2000, false, 0.4),   // faint: the flown path is drawn along it
    missionPts: pointsObject(0x9a7bff, 2000, 5),
    plan: lineObject(0xff9f1c, 64, false),
    planPts: pointsObject(0xff9f1c, 64, 9),
    quad: quadModel(color),
    missionKey: "",
  };
  o.plan.name = "plan"; o.planPts.name = "plan-points";
  for (const k of ["flown", "ref", "mission", "missionPts", "plan", "planPts", "quad"]) group.add(o[k]);
  scene3.scene.add(group);
  scene3.groups[key] = o;
  return o;
}

function setLine(obj, pts) {
  const a = obj.geometry.attributes.position;
  const n = Math.min(pts.length, a.count);
  for (let i = 0; i < n; i++) a.setXYZ(i, pts[i][0], pts[i][1], pts[i][2]);
  a.needsUpdate = true;
  obj.geometry.setDrawRange(0, n);
  obj.geometry.computeBoundingSphere();
  if (obj.computeLineDistances && obj.material.isLineDashedMaterial) obj.computeLineDistances();
}

function pathPoints(tr, n, cx, cy, cz) {
  const pts = [];
  const start = Math.max(0, n - MAX_PATH);
  for (let i = start; i < n; i++) {
    const r = tr.rows[i];
    if (r[cx] !== null && r[cy] !== null && r[cz] !== null) pts.push([r[cx], r[cy], r[cz]]);
  }
  return pts;
}

function renderScene() {
  const all = tracks();
  const T = cursorT();
  const keys = Object.keys(all);
  for (const [k, o] of Object.entries(scene3.groups)) o.group.visible = keys.includes(k);
  keys.forEach((key, i) => {
    const tr = all[key];
    const o = vehicleGroup((app.view === "replay" ? "replay:" : "") + key, i);
    const off = tr.status.offset || [0, 0, 0];
    o.group.position.set(off[0], off[1], off[2]);
    const n = tr.upto(T);
    const c = tr.col;
    setLine(o.flown, pathPoints(tr, n, c.x, c.y, c.z));
    setLine(o.ref, pathPoints(tr, n, c.rx, c.ry, c.rz));
    const mission = tr.status.mission || [];
    const mk = JSON.stringify(mission);
    if (mk !== o.missionKey) { setLine(o.mission, mission); setLine(o.missionPts, mission); o.missionKey = mk; }
    const plan = tr.planAt(T);
    const planPts = plan ? plan.p : [];
    setLine(o.plan, planPts); setLine(o.planPts, planPts);
    o.plan.userData.t = plan ? plan.t : null;
    const last = n > 0 ? tr.rows[n - 1] : null;
    o.quad.visible = !!(last && last[c.x] !== null);
    if (o.quad.visible) {
      o.quad.position.set(last[c.x], last[c.y], last[c.z]);
      const d = Math.PI / 180;
      // ATTITUDE is FRD in NED (yaw from north, clockwise); the scene is FLU in ENU:
      // heading = pi/2 - yaw, pitch flips sign, roll keeps it (intrinsic z-y-x)
      if (last[c.yaw] !== null) o.quad.rotation.set(last[c.roll] * d, -last[c.pitch] * d, Math.PI / 2 - last[c.yaw] * d, "ZYX");
    }
    if (key === app.selected && $("follow").checked && last && last[c.x] !== null) {
      const tgt = new THREE.Vector3(last[c.x] + off[0], last[c.y] + off[1], last[c.z] + off[2]);
      const delta = tgt.clone().sub(scene3.controls.target);
      scene3.controls.target.add(delta);
      scene3.camera.position.add(delta);
      scene3.controls.update();
    }
  });
  scene3.renderer.render(scene3.scene, scene3.camera);
}

// ---- plots (uPlot) --------------------------------------------------------------------------
const plots = {};
const PLOTS = [
  { id: "plot-err", title: "position error |p - p_ref| (m)", series: [["err", "error m", "#ff7b72"]] },
  { id: "plot-att", title: "attitude (deg)", series: [["roll", "roll", "#4ea3ff"], ["pitch", "pitch", "#3fb950"], ["yaw", "yaw", "#d29922"]] },
  { id: "plot-rpm", title: "rotor speeds (rpm)", series: [["w1", "rotor 1", "#4ea3ff"], ["w2", "rotor 2", "#3fb950"], ["w3", "rotor 3", "#ff7b72"], ["w4", "rotor 4", "#d2a8ff"]] },
  { id: "plot-dist", title: "disturbance estimate d (m/s\u00b2, ENU), thrust gain", series: [["de", "d east", "#4ea3ff"], ["dn", "d north", "#3fb950"], ["du", "d up", "#ff7b72"], ["gain", "thrust gain", "#e0e0e0", "g"]] },
];

function initPlots() {
  for (const p of PLOTS) {
    const el = $(p.id);
    const series = [{ label: "t (s)" }];
    const scales = { x: { time: false } };
    const axes = [{ stroke: "#8b96a3", grid: { stroke: "#222a33" } }, { stroke: "#8b96a3", grid: { stroke: "#222a33" }, size: 56 }];
    for (const [, label, color, scale] of p.series) {
      series.push({ label, stroke: color, width: 1.3, spanGaps: true, scale: scale || "y" });
      if (scale && !scales[scale]) { scales[scale] = {}; axes.push({ scale, side: 1, stroke: "#8b96a3", grid: { show: false }, size: 46 }); }
    }
    const opts = { title: p.title, width: Math.max(200, el.clientWidth - 4), height: 170, series, scales, axes,
                   legend: { live: true }, cursor: { drag: { x: true, y: false } } };
    plots[p.id] = { def: p, chart: new uPlot(opts, [[], ...p.series.map(() => [])], el) };
    new ResizeObserver(() => plots[p.id].chart.setSize({ width: Math.max(200, el.clientWidth - 4), height: 170 })).observe(el);
  }
}

function renderPlots() {
  const tr = selectedTrack();
  const T = cursorT();
  $("plots-title").textContent = tr ? `${tr.key}${tr.status.sysid ? " (system " + tr.status.sysid + ")" : ""}` : "no vehicle";
  const n = tr ? tr.upto(T) : 0;
  const win = Number($("plot-window").value);
  let i0 = 0;
  if (tr && win > 0 && n > 0) {
    const tEnd = tr.rows[n - 1][0];
    i0 = tr.upto(tEnd - win);
  }
  for (const { def, chart } of Object.values(plots)) {
    const cols = [[]].concat(def.series.map(() => []));
    if (tr) {
      const idx = def.series.map(([c]) => tr.col[c]);
      for (let i = i0; i < n; i++) {
        const r = tr.rows[i];
        cols[0].push(r[0]);
        for (let s = 0; s < idx.length; s++) cols[s + 1].push(r[idx[s]]);
      }
    }
    chart.setData(cols);
  }
}

// ---- side panel ---------------------------------------------------------------------------
const LANDED = ["undefined", "on ground", "in air", "taking off", "landing"];
const SYS_STATE = ["uninit", "boot", "calibrating", "standby", "active", "critical", "emergency", "poweroff", "terminating"];

function renderVehicles() {
  // one button per vehicle, kept across renders (rebuilt only when the set of vehicles changes,
  // so a click always lands); its mode and selection are updated in place
  const nav = $("vehicles");
  const all = tracks();
  const keys = Object.keys(all);
  if (!app.selected || !all[app.selected]) app.selected = keys[0] || null;
  if (nav.dataset.keys !== keys.join(",")) {
    nav.dataset.keys = keys.join(",");
    nav.replaceChildren(...keys.map((k, i) => {
      const b = document.createElement("button");
      b.dataset.vehicle = k;
      b.innerHTML = `<span class="sw" style="background:${COLORS[i % COLORS.length]}"></span>${k} <span class="mode"></span>`;
      b.onclick = () => { app.selected = k; app.dirty = true; };
      return b;
    }));
  }
  for (const b of nav.children) {
    const tr = all[b.dataset.vehicle];
    const mode = (tr && tr.statusAt(cursorT()).mode) || "-";
    const m = b.querySelector(".mode");
    if (m.textContent !== mode) m.textContent = mode;
    const cls = b.dataset.vehicle === app.selected ? "sel" : "";
    if (b.className !== cls) b.className = cls;
  }
}

function renderSide() {
  const tr = selectedTrack();
  const live = app.view === "live";
  for (const b of document.querySelectorAll("#actions button")) b.disabled = !live || !tr || tr.status.link !== "up";
  if (!tr) { $("status-vehicle").textContent = "no vehicle"; return; }
  const T = cursorT();
  const st = tr.statusAt(T);
  $("status-vehicle").textContent = `${tr.key}  system ${st.sysid ?? "?"}  ${st.connect || ""}`;
  $("status-mode").textContent = st.mode || "-";
  const armed = $("status-armed");
  armed.textContent = st.armed ? "ARMED" : "disarmed";
  armed.className = "badge " + (st.armed ? "armed" : "");
  $("status-link").textContent = (st.link || "-") + (st.signing ? " (signed)" : "") + (st.link_error ? ` - ${st.link_error}` : "");
  const mission = st.mission_total ? `, mission item ${st.mission_seq}/${st.mission_total}` : "";
  $("status-state").textContent = `${SYS_STATE[st.system_status] ?? "-"}, ${LANDED[st.landed_state] ?? "-"}${mission}`;
  const n = tr.upto(T);
  $("status-time").textContent = n ? `t = ${tr.rows[n - 1][0].toFixed(1)} s  (${st.messages ?? 0} msgs)` : "-";
  const p = st.params || {};
  const w = ["SIM_WIND_SPD", "SIM_WIND_DIR", "SIM_GUST_SPD"].filter((k) => k in p);
  $("status-weather").textContent = w.length ? w.map((k) => `${k.slice(4).toLowerCase()} ${p[k]}`).join("  ") : "-";
  $("health").replaceChildren(...(st.health || []).map((h) => {
    const s = document.createElement("span");
    s.textContent = h.name.toLowerCase();
    s.className = !h.enabled ? "dis" : h.healthy ? "ok" : "bad";
    s.title = `${h.name}: ${h.enabled ? "enabled" : "disabled"}, ${h.healthy ? "healthy" : "NOT healthy"}`;
    return s;
  }));
  const log = $("log");
  const texts = tr.texts.filter((t) => T === Infinity || t.t === null || t.t <= T).slice(-300);
  const key = `${tr.key}:${texts.length}:${texts.length ? texts[texts.length - 1].text : ""}`;
  if (log.dataset.key !== key) {
    log.dataset.key = key;
    log.replaceChildren(...texts.map((t) => {
      const li = document.createElement("li");
      li.className = "s" + t.severity;
      li.textContent = `${t.t === null ? "" : t.t.toFixed(1).padStart(7)}  ${t.text}`;
      return li;
    }));
    log.scrollTop = log.scrollHeight;
  }
}

function renderFeed() {
  const f = $("feed");
  if (app.view === "replay") { f.textContent = `replay: ${app.replay.name}`; f.className = "badge on"; }
  else { f.textContent = app.wsOpen ? "live" : "disconnected"; f.className = "badge " + (app.wsOpen ? "on" : "off"); }
  $("replay-time").textContent = app.view === "replay" ? `t = ${app.cursor.toFixed(1)} s` : "live";
}

function render() {
  renderFeed();
  renderVehicles();
  renderSide();
  renderScene();
}

// ---- live feed ------------------------------------------------------------------------------
function connectFeed() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.onopen = () => { app.wsOpen = true; app.dirty = true; };
  ws.onclose = () => { app.wsOpen = false; app.dirty = true; setTimeout(connectFeed, 1000); };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    app.wsMessages++;
    if (msg.type === "snapshot") {
      app.live = {};
      for (const [k, snap] of Object.entries(msg.vehicles)) app.live[k] = new Track(snap);
    } else if (msg.type === "update") {
      for (const u of msg.vehicles) {
        if (app.live[u.key]) app.live[u.key].add(u);
      }
    }
    app.dirty = true;
  };
}

// ---- actions ------------------------------------------------------------------------------
async function act(action, args = {}) {
  const tr = selectedTrack();
  if (!tr || app.view !== "live") return;
  const res = $("result");
  res.className = "";
  res.textContent = `${tr.key}: ${action} ...`;
  let out;
  try {
    const r = await fetch("/api/action", { method: "POST", headers: { "Content-Type": "application/json" },
                                           body: JSON.stringify({ vehicle: tr.key, action, args }) });
    out = await r.json();
  } catch (e) {
    out = { ok: false, error: String(e) };
  }
  app.lastResult = Object.assign({ action, vehicle: tr.key }, out);
  res.className = out.ok ? "ok" : "bad";
  res.textContent = `${tr.key}: ${out.ok ? out.message : out.error}`;
}

function initActions() {
  for (const b of document.querySelectorAll("button[data-action]")) {
    b.onclick = () => act(b.dataset.action, b.dataset.action === "takeoff" ? { alt_m: Number($("takeoff-alt").value) } : {});
  }
  for (const b of document.querySelectorAll("button[data-param]")) {
    b.onclick = () => act("set_params", { params: { [b.dataset.param]: Number($("param-" + b.dataset.param).value) } });
  }
  $("weather-calm").onclick = () => act("set_params", { params: { SIM_WIND_SPD: 0, SIM_WIND_TURB: 0, SIM_GUST_SPD: 0 } });
  $("weather-breeze").onclick = () => act("set_params", { params: { SIM_WIND_SPD: 3 } });
  $("weather-wind").onclick = () => act("set_params", { params: { SIM_WIND_SPD: 6 } });
  $("failure-inject").onclick = () => act("inject_failure", {
    unit: $("failure-unit").value, type: $("failure-type").value, instance: Number($("failure-instance").value) });
}

// ---- replay -------------------------------------------------------------------------------
function enterReplay(data) {
  const vehicles = {};
  for (const [k, snap] of Object.entries(data.vehicles)) vehicles[k] = new Track(snap);
  app.replay = { name: data.name, vehicles };
  const ranges = Object.values(vehicles).map((t) => t.tRange()).filter(Boolean);
  const t0 = Math.min(...ranges.map((r) => r[0])), t1 = Math.max(...ranges.map((r) => r[1]));
  const s = $("replay-slider");
  s.min = String(t0); s.max = String(t1); s.value = String(t1);
  for (const id of ["replay-slider", "replay-play", "replay-speed", "replay-live"]) $(id).disabled = false;
  app.view = "replay";
  app.cursor = t1;
  app.selected = Object.keys(vehicles)[0];
  app.dirty = true;
}

async function openReplay(body, name) {
  const res = $("result");
  res.className = ""; res.textContent = `opening ${name} ...`;
  const r = body ? await fetch("/api/replay", { method: "POST", body, headers: { "Content-Type": "application/octet-stream", "X-Filename": name } })
                 : await fetch("/api/replay");
  const data = await r.json();
  if (!r.ok) { res.className = "bad"; res.textContent = data.error || `replay failed (${r.status})`; return; }
  enterReplay(data);
  res.className = "ok"; res.textContent = `replay of ${data.name}: ${data.messages} messages, ${Object.keys(data.vehicles).length} vehicle(s)`;
}

function initReplay() {
  $("tlog-file").onchange = async (ev) => {
    const f = ev.target.files[0];
    if (f) await openReplay(await f.arrayBuffer(), f.name);
    ev.target.value = "";
  };
  $("replay-slider").oninput = (ev) => { app.cursor = Number(ev.target.value); app.view = "replay"; app.dirty = true; };
  $("replay-live").onclick = () => { app.view = "live"; app.playing = false; $("replay-play").innerHTML = "&#9654;"; app.dirty = true; };
  $("replay-play").onclick = () => {
    if (app.view !== "replay") app.view = "replay";
    const s = $("replay-slider");
    if (!app.playing && app.cursor >= Number(s.max)) app.cursor = Number(s.min);
    app.playing = !app.playing;
    $("replay-play").innerHTML = app.playing ? "&#10074;&#10074;" : "&#9654;";
  };
  $("replay-open-preloaded").onclick = () => openReplay(null, "");
}

let lastFrame = performance.now();
function tick(now) {
  const dt = (now - lastFrame) / 1000;
  lastFrame = now;
  if (app.playing && app.view === "replay") {
    const s = $("replay-slider");
    app.cursor = Math.min(Number(s.max), app.cursor + dt * Number($("replay-speed").value));
    s.value = String(app.cursor);
    if (app.cursor >= Number(s.max)) { app.playing = false; $("replay-play").innerHTML = "&#9654;"; }
    app.dirty = true;
  }
  if (app.dirty) { app.dirty = false; render(); }
  requestAnimationFrame(tick);
}

let plotsDue = true;
setInterval(() => { plotsDue = true; }, 250);
function plotTick() { if (plotsDue) { plotsDue = false; renderPlots(); } requestAnimationFrame(plotTick); }

// ---- test hooks ---------------------------------------------------------------------------
window.gcs = {
  get ready() { return scene3.renderer !== null; },
  get wsMessages() { return app.wsMessages; },
  get view() { return app.view; },
  get lastResult() { return app.lastResult; },
  vehicles() { return Object.keys(tracks()); },
  rows(key) { const t = tracks()[key]; return t ? t.upto(cursorT()) : 0; },
  status(key) { const t = tracks()[key]; return t ? t.statusAt(cursorT()) : null; },
  /** the plan as drawn: world ENU points (home offset included) and the plan's time */
  plan(key) {
    const o = scene3.groups[(app.view === "replay" ? "replay:" : "") + key];
    if (!o) return null;
    const a = o.planPts.geometry.attributes.position, n = o.planPts.geometry.drawRange.count;
    const off = o.group.position, pts = [];
    for (let i = 0; i < n; i++) pts.push([a.getX(i) + off.x, a.getY(i) + off.y, a.getZ(i) + off.z]);
    return { t: o.plan.userData.t, points: pts, lineVertices: o.plan.geometry.drawRange.count };
  },
  /** the vehicle model's drawn position (world ENU) */
  vehiclePosition(key) {
    const o = scene3.groups[(app.view === "replay" ? "replay:" : "") + key];
    if (!o || !o.quad.visible) return null;
    const p = new THREE.Vector3(); o.quad.getWorldPosition(p);
    return [p.x, p.y, p.z];
  },
  /** the vehicle's reported position (world ENU) in the last row at or before vehicle time t */
  rowAt(key, t) {
    const tr = tracks()[key];
    const n = tr ? tr.upto(t) : 0;
    if (!n) return null;
    const r = tr.rows[n - 1], c = tr.col, off = tr.status.offset || [0, 0, 0];
    return { t: r[0], p: [r[c.x] + off[0], r[c.y] + off[1], r[c.z] + off[2]] };
  },
  setCursor(t) { app.view = "replay"; app.cursor = t; $("replay-slider").value = String(t); app.dirty = true; },
  plotPoints(id) { const p = plots[id]; return p ? p.chart.data[0].length : 0; },
};

async function main() {
  initScene();
  initPlots();
  initActions();
  initReplay();
  connectFeed();
  requestAnimationFrame(tick);
  requestAnimationFrame(plotTick);
  try {
    const info = await (await fetch("/api/info")).json();
    if (info.replay) {
      const b = $("replay-open-preloaded");
      b.textContent = `Open ${info.replay}`; b.hidden = false;
      if (!info.vehicles.length) await openReplay(null, info.replay);
    }
  } catch (e) { /* the feed shows the server's state */ }
}
main();
