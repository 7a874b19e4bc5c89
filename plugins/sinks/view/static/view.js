// The axisbridge live view: every actor's calc X positions as a skeleton (three.js), the hub's status, one scrolling plot.
// Messages (plugins/sinks/view/messages.py): JSON text "skeleton" and "status", binary "frames":
// u32 header length H, H bytes of JSON header, then per actor 6n float32: X (n x 3, m, N-E-D), |V|, |A|, |W| (n each).
// Scene axes are BVH's (X north, Y up, Z east): a calc X (n, e, d) is drawn at (n, -d, e).
// The page sends nothing on its WebSocket. What it shows is also in the DOM for tests:
// #actors rows carry data-actor / data-fps, body[data-frames] counts frames messages,
// body[data-body-box] is "x0,y0,x1,y1" (CSS pixels of the canvas) around every drawn joint.
import * as THREE from "three";
import { OrbitControls } from "three/addons/OrbitControls.js";

const SPACING = 1.5; // metres between actors placed side by side (along east)
const HISTORY = 300; // plot samples kept per actor (10 s at 30 messages a second)
const QUANTITIES = 4; // |V|, |A|, |W|, height
const COLORS = [0x4fc3f7, 0xffb74d, 0x81c784, 0xe57373, 0xba68c8, 0xfff176, 0x4db6ac, 0xf06292];
const QUANTITY_NAMES = ["|V| m/s", "|A| g (gravity included)", "|W| rad/s", "height m (above the floor)"];

const actors = new Map(); // name -> actor record (see addActor)
let framesSeen = 0;
let status = null;

// ------------------------------------------------------------------ scene
const canvas = document.getElementById("canvas");
let renderer = null;
try {
  renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
} catch (err) {
  document.getElementById("connection").textContent = "WebGL unavailable: " + err.message;
}
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x14171c);
const camera = new THREE.PerspectiveCamera(45, 1, 0.05, 200);
camera.position.set(3.0, 1.6, 3.0);
const controls = renderer ? new OrbitControls(camera, renderer.domElement) : null;
if (controls) {
  controls.target.set(0, 0.9, 0);
  controls.update();
}
const grid = new THREE.GridHelper(6, 12, 0x59606c, 0x3a414d);
scene.add(grid);
const axes = new THREE.AxesHelper(0.3); // red north, green up, blue east
scene.add(axes);

function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (!w || !h) return;
  if (renderer) renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
window.addEventListener("resize", resize);

function addActor(name, bones, parents) {
  const old = actors.get(name);
  const slot = old ? old.slot : actors.size;
  if (old) scene.remove(old.group);
  const n = bones.length;
  const pairs = [];
  parents.forEach((p, i) => { if (p >= 0 && p < n) pairs.push(i, p); });
  const color = COLORS[slot % COLORS.length];
  const lineGeom = new THREE.BufferGeometry();
  lineGeom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(pairs.length * 3), 3));
  const pointGeom = new THREE.BufferGeometry();
  pointGeom.setAttribute("position", new THREE.BufferAttribute(new Float32Array(n * 3), 3));
  const group = new THREE.Group();
  group.add(new THREE.LineSegments(lineGeom, new THREE.LineBasicMaterial({ color })));
  group.add(new THREE.Points(pointGeom, new THREE.PointsMaterial({ color: 0xffffff, size: 0.035 })));
  group.position.set(0, 0, slot * SPACING);
  group.visible = false; // until its first frame
  scene.add(group);
  const record = {
    name, slot, bones, parents, pairs, lineGeom, pointGeom, group, frame: null, floor: Infinity,
    history: new Float32Array(HISTORY * n * QUANTITIES), head: 0, count: 0,
  };
  actors.set(name, record);
  refreshActorSelect();
}

function takeFrames(buffer) {
  const view = new DataView(buffer);
  const size = view.getUint32(0, true);
  const header = JSON.parse(new TextDecoder().decode(new Uint8Array(buffer, 4, size)));
  let offset = 4 + size;
  for (const item of header.actors) {
    const n = item.bones;
    const data = new Float32Array(buffer, offset, n * 6);
    offset += n * 24;
    const a = actors.get(item.actor);
    if (!a || a.bones.length !== n) continue; // its skeleton message comes first; a mismatch waits for the next
    a.frame = item.frame;
    const pts = a.pointGeom.attributes.position.array;
    for (let i = 0; i < n; i++) {
      pts[3 * i] = data[3 * i];
      pts[3 * i + 1] = -data[3 * i + 2];
      pts[3 * i + 2] = data[3 * i + 1];
      if (pts[3 * i + 1] < a.floor) a.floor = pts[3 * i + 1];
    }
    // X is relative to the hip at the first frame: the lowest joint seen so far stands on the grid
    a.group.position.y = -a.floor;
    const seg = a.lineGeom.attributes.position.array;
    for (let k = 0; k < a.pairs.length; k++) {
      const j = a.pairs[k];
      seg[3 * k] = pts[3 * j];
      seg[3 * k + 1] = pts[3 * j + 1];
      seg[3 * k + 2] = pts[3 * j + 2];
    }
    a.pointGeom.attributes.position.needsUpdate = true;
    a.lineGeom.attributes.position.needsUpdate = true;
    a.pointGeom.computeBoundingSphere();
    a.lineGeom.computeBoundingSphere();
    a.group.visible = true;
    const row = a.head * n * QUANTITIES;
    for (let i = 0; i < n; i++) {
      a.history[row + i * QUANTITIES] = data[3 * n + i];
      a.history[row + i * QUANTITIES + 1] = data[4 * n + i];
      a.history[row + i * QUANTITIES + 2] = data[5 * n + i];
      a.history[row + i * QUANTITIES + 3] = -data[3 * i + 2];
    }
    a.head = (a.head + 1) % HISTORY;
    a.count = Math.min(a.count + 1, HISTORY);
  }
  framesSeen += 1;
  document.body.dataset.frames = String(framesSeen);
  plotDirty = true;
}

// ------------------------------------------------------------------ follow and the drawn region
const centre = new THREE.Vector3();
const shift = new THREE.Vector3();
let lastFollow = performance.now();
function follow() {
  const now = performance.now();
  const alpha = 1 - Math.exp(-(now - lastFollow) / 250); // the camera catches up with a time constant of 0.25 s
  lastFollow = now;
  let k = 0;
  centre.set(0, 0, 0);
  for (const a of actors.values()) {
    if (!a.group.visible) continue;
    const p = a.pointGeom.attributes.position.array;
    centre.x += p[0] + a.group.position.x;
    centre.y += p[1] + a.group.position.y;
    centre.z += p[2] + a.group.position.z;
    k += 1;
  }
  if (!k) return;
  centre.divideScalar(k);
  centre.y = 0.9;
  shift.subVectors(centre, controls.target).multiplyScalar(alpha);
  controls.target.add(shift);
  camera.position.add(shift);
  grid.position.set(Math.round(controls.target.x), 0, Math.round(controls.target.z)); // the floor stays under the actors
}

const probe = new THREE.Vector3();
function bodyBox() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const a of actors.values()) {
    if (!a.group.visible) continue;
    const p = a.pointGeom.attributes.position.array;
    for (let i = 0; i < p.length; i += 3) {
      probe.set(p[i], p[i + 1], p[i + 2]).add(a.group.position).project(camera);
      if (probe.z > 1) continue;
      const x = (probe.x + 1) / 2 * w, y = (1 - probe.y) / 2 * h;
      x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
    }
  }
  if (x0 <= x1) document.body.dataset.bodyBox = [x0, y0, x1, y1].map((v) => v.toFixed(1)).join(",");
}

function animate() {
  requestAnimationFrame(animate);
  resize();
  if (controls) {
    if (document.getElementById("follow").checked) follow();
    controls.update();
  }
  if (renderer) renderer.render(scene, camera);
  bodyBox();
  if (plotDirty) drawPlot();
}

// ------------------------------------------------------------------ status panel (textContent only: names are data)
function cell(row, text, cls) {
  const td = row.insertCell();
  td.textContent = text;
  if (cls) td.className = cls;
  return td;
}

// "calibrating (pose 2 of 5: A-pose, hold 1 s)", "tracking", "waiting for modules", as serve's live line words it
function calibrationText(cal) {
  if (cal.state === "calibrating") {
    let text = `calibrating (pose ${cal.pose} of ${cal.poses}: ${cal.pose_name}, hold ${fmt(cal.hold_s, 1)} s)`;
    if (typeof cal.residual_deg === "number") text += `, last residual ${fmt(cal.residual_deg, 2)} deg`;
    return text;
  }
  if (cal.state === "waiting") return "waiting for modules";
  return String(cal.state);
}

function fmt(v, digits = 1) {
  return typeof v === "number" && isFinite(v) ? v.toFixed(digits) : "-";
}

function takeStatus(st) {
  status = st;
  const fps = st.fps || {};
  const body = document.querySelector("#actors tbody");
  body.replaceChildren();
  for (const name of new Set([...Object.keys(fps), ...actors.keys()])) {
    const row = body.insertRow();
    row.dataset.actor = name;
    row.dataset.fps = String(fps[name] ?? 0);
    cell(row, name);
    cell(row, fmt(fps[name]), "num");
    const a = actors.get(name);
    cell(row, a && a.frame !== null ? String(a.frame) : "-", "num");
  }
  const sources = document.querySelector("#sources tbody");
  sources.replaceChildren();
  const stats = st.source_stats || {};
  for (const [name, state] of Object.entries(st.sources || {})) {
    const row = sources.insertRow();
    row.dataset.source = name;
    cell(row, name);
    cell(row, String(state), "state-" + String(state));
    const extra = stats[name] || {};
    // a sensor source's calibration (docs/protocol.md "status"): the pose it waits for, or tracking
    const cal = extra.calibration;
    if (cal && typeof cal === "object") {
      const r2 = sources.insertRow();
      r2.dataset.calibration = String(cal.state);
      cell(r2, "");
      cell(r2, calibrationText(cal), "state-" + String(cal.state));
    }
  }
  const sinks = document.querySelector("#sinks tbody");
  sinks.replaceChildren();
  const sinkStats = st.sinks || {};
  for (const [name, dropped] of Object.entries(st.dropped || {})) {
    const row = sinks.insertRow();
    row.dataset.sink = name;
    cell(row, name);
    cell(row, String((sinkStats[name] || {}).published ?? "-"), "num");
    cell(row, String(dropped), "num");
  }
  const v = st.view || {};
  document.getElementById("view-counters").textContent =
    `view: ${v.subscribers ?? "-"} page(s), ${v.sent ?? "-"} sent, ${v.dropped ?? "-"} dropped for slow pages` +
    (st.truncated ? " (status truncated)" : "");
}

// ------------------------------------------------------------------ plot
const actorSelect = document.getElementById("plot-actor");
const boneSelect = document.getElementById("plot-bone");
const quantitySelect = document.getElementById("plot-quantity");
let plotDirty = true;

function option(select, value) {
  const o = document.createElement("option");
  o.value = value;
  o.textContent = value;
  select.appendChild(o);
}

function refreshActorSelect() {
  const chosen = actorSelect.value;
  actorSelect.replaceChildren();
  for (const name of actors.keys()) option(actorSelect, name);
  if (actors.has(chosen)) actorSelect.value = chosen;
  refreshBoneSelect();
}

function refreshBoneSelect() {
  const a = actors.get(actorSelect.value);
  const chosen = boneSelect.value;
  boneSelect.replaceChildren();
  if (!a) return;
  for (const b of a.bones) option(boneSelect, b);
  boneSelect.value = a.bones.includes(chosen) ? chosen : a.bones.includes("RightFoot") ? "RightFoot" : a.bones[0];
  plotDirty = true;
}
actorSelect.addEventListener("change", refreshBoneSelect);
boneSelect.addEventListener("change", () => { plotDirty = true; });
quantitySelect.addEventListener("change", () => { plotDirty = true; });

const plot = document.getElementById("plot");
const g = plot.getContext("2d");
function drawPlot() {
  plotDirty = false;
  const w = plot.width, h = plot.height;
  g.fillStyle = "#111419";
  g.fillRect(0, 0, w, h);
  const a = actors.get(actorSelect.value);
  const bone = a ? a.bones.indexOf(boneSelect.value) : -1;
  if (!a || bone < 0 || !a.count) return;
  const q = Number(quantitySelect.value);
  const n = a.bones.length;
  const values = new Float32Array(a.count);
  for (let k = 0; k < a.count; k++) {
    const row = (a.head - a.count + k + HISTORY) % HISTORY;
    values[k] = a.history[(row * n + bone) * QUANTITIES + q];
    if (q === 3) values[k] -= a.floor; // height above the lowest joint seen, the grid the body stands on
  }
  let lo = q === 3 ? Math.min(0, ...values) : 0, hi = Math.max(...values);
  if (!(hi > lo)) hi = lo + 1;
  g.strokeStyle = "#4fc3f7";
  g.lineWidth = 1.5;
  g.beginPath();
  for (let k = 0; k < values.length; k++) {
    const x = w - (values.length - 1 - k) * (w / (HISTORY - 1));
    const y = h - 14 - (values[k] - lo) / (hi - lo) * (h - 28);
    if (k) g.lineTo(x, y); else g.moveTo(x, y);
  }
  g.stroke();
  g.fillStyle = "#8d97a8";
  g.font = "11px system-ui, sans-serif";
  g.fillText(`${QUANTITY_NAMES[q]}  max ${fmt(hi, 2)}  now ${fmt(values[values.length - 1], 2)}`, 4, 11);
  plot.dataset.quantity = String(q); // what is plotted and its newest value, for tests and scripts
  plot.dataset.bone = boneSelect.value;
  plot.dataset.now = String(values[values.length - 1]);
  plot.dataset.min = String(Math.min(...values));
  g.fillText(`${fmt(lo, 2)}`, 4, h - 3);
  g.fillText(`${(HISTORY / 30).toFixed(0)} s`, w - 26, h - 3);
}

// ------------------------------------------------------------------ the WebSocket
const badge = document.getElementById("connection");
let retry = 250;
function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  ws.binaryType = "arraybuffer";
  ws.onopen = () => { badge.textContent = "live"; badge.className = "badge open"; retry = 250; };
  ws.onmessage = (event) => {
    if (typeof event.data !== "string") { takeFrames(event.data); return; }
    const msg = JSON.parse(event.data);
    if (msg.type === "skeleton") addActor(msg.actor, msg.bones, msg.parents);
    else if (msg.type === "status") takeStatus(msg);
  };
  ws.onclose = () => {
    badge.textContent = "disconnected: retrying";
    badge.className = "badge closed";
    setTimeout(connect, retry);
    retry = Math.min(retry * 2, 5000);
  };
}

connect();
animate();
window.axisbridgeView = { actors, camera, controls, grid, scene }; // for the browser's console and the tests
