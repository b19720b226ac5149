// torchtrack annotate: the page. No libraries, no network beyond its own server.
// Coordinates: image pixels, the centre of pixel (i, j) at (i, j) (INTERFACE.md); the frame
// image is drawn from (-0.5, -0.5), so the world group's coordinates are exactly these.
"use strict";

const SVG_NS = "http://www.w3.org/2000/svg";
const COLOURS = { r: "#e62828", l: "#1e78e6", c: "#28be28" };
const HANDLE_PX = 7;        // handle radius on screen
const LABEL_PX = 11;        // label size on screen
const MIN_SCALE = 0.05, MAX_SCALE = 40;

const S = {
  info: null,               // /api/state
  joints: {},               // name -> [u, v] on the annotated frame
  calib: {},                // name -> [u, v] on the calibration frame
  widths: {},               // segment -> px, only those the user set
  extra: {},                // keys of the starting INIT the page does not edit (principal_px)
  frame: 0,
  calibOn: false,
  calibFrame: 0,
  view: "main",             // "main" or "calib"
  selected: null,           // joint name
  selectedSegment: null,
  tx: 0, ty: 0, scale: 1,   // world -> screen: screen = world * scale + t
};

const $ = (id) => document.getElementById(id);
const round1 = (x) => Math.round(x * 10) / 10;

function el(tag, attrs, parent) {
  const e = document.createElementNS(SVG_NS, tag);
  for (const [k, v] of Object.entries(attrs || {})) e.setAttribute(k, v);
  if (parent) parent.appendChild(e);
  return e;
}

function side(name) { return S.info.sides[S.info.joints.indexOf(name)]; }

function label(name) {
  return name.replace(/^r_/, "R ").replace(/^l_/, "L ");
}

// ---------------------------------------------------------------- loading a guess

function applyInit(init) {
  S.joints = {};
  for (const n of S.info.joints) {
    const p = init.joints && init.joints[n];
    S.joints[n] = p ? [Number(p[0]), Number(p[1])] : null;
  }
  S.frame = Number.isInteger(init.frame) ? init.frame : S.info.frame;
  S.widths = Object.assign({}, init.widths_px || {});
  $("height-m").value = init.height_m != null ? init.height_m : "";
  $("focal-px").value = init.focal_px != null ? init.focal_px : "";
  S.extra = {};
  for (const [k, v] of Object.entries(init)) {
    if (!["frame", "joints", "widths_px", "height_m", "focal_px", "calibration"].includes(k)
        && !k.startsWith("_")) S.extra[k] = v;
  }
  const cal = init.calibration;
  S.calibOn = !!cal;
  S.calibTouched = !!cal;
  S.calibFrame = cal ? cal.frame : Math.min(S.frame + 1, S.info.frame_count - 1);
  S.calib = {};
  for (const n of S.info.calibration_joints) {
    const p = cal && cal.joints && cal.joints[n];
    S.calib[n] = p ? [Number(p[0]), Number(p[1])] : (S.joints[n] ? S.joints[n].slice() : [0, 0]);
  }
  $("frame").value = S.frame;
  $("calib-on").checked = S.calibOn;
  $("calib-frame").value = S.calibFrame;
  syncCalibControls();
  showWarnings(init._warnings || []);
  buildWidthTable();
  setView("main");
}

// ---------------------------------------------------------------- the annotation

function currentInit() {
  const init = Object.assign({}, S.extra);
  init.frame = S.frame;
  init.joints = {};
  for (const n of S.info.joints) {
    if (S.joints[n]) init.joints[n] = [round1(S.joints[n][0]), round1(S.joints[n][1])];
  }
  const h = parseFloat($("height-m").value);
  if (!Number.isNaN(h)) init.height_m = h;
  const f = parseFloat($("focal-px").value);
  if (!Number.isNaN(f)) init.focal_px = f;
  const widths = {};
  for (const [k, v] of Object.entries(S.widths)) if (v != null && v !== "") widths[k] = Number(v);
  if (Object.keys(widths).length) init.widths_px = widths;
  if (S.calibOn) {
    const joints = {};
    for (const n of S.info.calibration_joints) {
      joints[n] = [round1(S.calib[n][0]), round1(S.calib[n][1])];
    }
    init.calibration = { frame: S.calibFrame, joints };
  }
  return init;
}

// Body height in pixels from the marked joints: head top to the ankles spans
// 1 - ankle_height_fraction of the standing height (skeleton.py).
function bodyHeightPx() {
  const j = S.joints;
  if (!j.head || !j.r_ankle || !j.l_ankle) return 0;
  const au = (j.r_ankle[0] + j.l_ankle[0]) / 2, av = (j.r_ankle[1] + j.l_ankle[1]) / 2;
  return Math.hypot(j.head[0] - au, j.head[1] - av) / (1 - S.info.ankle_height_fraction);
}

function defaultWidth(seg) {
  return S.info.width_fractions[S.info.segments.indexOf(seg)] * bodyHeightPx();
}

function widthOf(seg) {
  const v = S.widths[seg];
  if (v != null && v !== "" && !Number.isNaN(Number(v))) return Number(v);
  return defaultWidth(seg);
}

// ---------------------------------------------------------------- drawing

function points() { return S.view === "main" ? S.joints : S.calib; }

function visibleJoints() {
  return S.view === "main" ? S.info.joints : S.info.calibration_joints;
}

function draw() {
  const rects = $("rects"), bones = $("bones"), handles = $("handles");
  rects.replaceChildren(); bones.replaceChildren(); handles.replaceChildren();
  const P = points(), names = visibleJoints();
  const k = 1 / S.scale;
  if (S.view === "main") {
    S.info.segments.forEach((seg, s) => {
      const child = seg, parent = S.info.joints[S.info.parents[s + 1]];
      const a = P[parent], b = P[child];
      if (!a || !b) return;
      const dx = b[0] - a[0], dy = b[1] - a[1], len = Math.hypot(dx, dy) || 1;
      const w = widthOf(seg) / 2, nx = -dy / len * w, ny = dx / len * w;
      const pts = [[a[0] + nx, a[1] + ny], [b[0] + nx, b[1] + ny],
                   [b[0] - nx, b[1] - ny], [a[0] - nx, a[1] - ny]];
      const poly = el("polygon", {
        points: pts.map((p) => p.join(",")).join(" "), class: "segment",
        fill: COLOURS[side(child)], "fill-opacity": 0.18, stroke: COLOURS[side(child)],
        "stroke-opacity": 0.5, "stroke-width": k, "data-segment": seg, id: "segment-" + seg,
      }, rects);
      if (S.selectedSegment === seg) { poly.classList.add("selected"); poly.setAttribute("stroke-width", 2 * k); }
      poly.addEventListener("pointerdown", (ev) => { ev.stopPropagation(); selectSegment(seg); });
    });
  }
  for (const n of names) {
    const j = S.info.joints.indexOf(n), parent = S.info.joints[S.info.parents[j]];
    if (!P[n] || !P[parent] || !names.includes(parent)) continue;
    el("line", { x1: P[parent][0], y1: P[parent][1], x2: P[n][0], y2: P[n][1], class: "bone",
      stroke: COLOURS[side(n)], "stroke-width": 2 * k }, bones);
  }
  for (const n of names) {
    if (!P[n]) continue;
    const c = el("circle", { cx: P[n][0], cy: P[n][1], r: HANDLE_PX * k, id: "joint-" + n,
      class: "handle" + (S.selected === n ? " selected" : ""), fill: COLOURS[side(n)],
      "fill-opacity": 0.85, "stroke-width": 1.5 * k, "data-joint": n }, handles);
    c.addEventListener("pointerdown", (ev) => startDrag(ev, n));
    // Right-side labels to the left of their handle, left-side ones to the right, so that
    // the pairs do not overlap; the pelvis, between the hips, is labelled below.
    const sd = side(n), gap = (HANDLE_PX + 3) * k;
    const pos = n === "pelvis"
      ? { x: P[n][0], y: P[n][1] + gap + LABEL_PX * k, "text-anchor": "middle" }
      : { x: P[n][0] + (sd === "r" ? -gap : gap), y: P[n][1] - (HANDLE_PX - 2) * k,
          "text-anchor": sd === "r" ? "end" : "start" };
    const t = el("text", Object.assign(pos, { class: "handle-label", "font-size": LABEL_PX * k,
      "stroke-width": 3 * k }), handles);
    t.textContent = label(n);
  }
  updateJointTable();
  updateWidthPlaceholders();
}

function applyTransform() {
  $("world").setAttribute("transform", `translate(${S.tx},${S.ty}) scale(${S.scale})`);
  $("zoom-level").textContent = Math.round(S.scale * 100) + "%";
  draw();
}

function fit() {
  const r = $("canvas").getBoundingClientRect();
  const W = S.info.width, H = S.info.height;
  S.scale = Math.min(r.width / W, r.height / H) * 0.98;
  S.tx = (r.width - W * S.scale) / 2 + 0.5 * S.scale;
  S.ty = (r.height - H * S.scale) / 2 + 0.5 * S.scale;
  applyTransform();
}

function zoomAt(factor, sx, sy) {
  const s = Math.min(MAX_SCALE, Math.max(MIN_SCALE, S.scale * factor));
  const wx = (sx - S.tx) / S.scale, wy = (sy - S.ty) / S.scale;
  S.scale = s; S.tx = sx - wx * s; S.ty = sy - wy * s;
  applyTransform();
}

function zoomCentre(factor) {
  const r = $("canvas").getBoundingClientRect();
  zoomAt(factor, r.width / 2, r.height / 2);
}

function toWorld(ev) {
  const r = $("canvas").getBoundingClientRect();
  return [(ev.clientX - r.left - S.tx) / S.scale, (ev.clientY - r.top - S.ty) / S.scale];
}

// ---------------------------------------------------------------- interaction

let drag = null;            // {joint, dx, dy} or {pan: true, x, y, tx, ty}

function startDrag(ev, name) {
  ev.stopPropagation(); ev.preventDefault();
  select(name);
  const [wx, wy] = toWorld(ev), p = points()[name];
  drag = { joint: name, dx: p[0] - wx, dy: p[1] - wy };
  $("canvas").setPointerCapture(ev.pointerId);
}

function onPointerDown(ev) {
  drag = { pan: true, x: ev.clientX, y: ev.clientY, tx: S.tx, ty: S.ty };
  $("canvas").classList.add("panning");
  $("canvas").setPointerCapture(ev.pointerId);
}

function onPointerMove(ev) {
  if (!drag) return;
  if (drag.pan) {
    S.tx = drag.tx + ev.clientX - drag.x; S.ty = drag.ty + ev.clientY - drag.y;
    applyTransform();
    return;
  }
  const [wx, wy] = toWorld(ev);
  const W = S.info.width, H = S.info.height;
  if (S.view === "calib") S.calibTouched = true;
  points()[drag.joint] = [Math.min(W - 1, Math.max(0, round1(wx + drag.dx))),
                          Math.min(H - 1, Math.max(0, round1(wy + drag.dy)))];
  draw();
}

function onPointerUp() {
  if (drag && !drag.pan) scheduleCheck();
  drag = null;
  $("canvas").classList.remove("panning");
}

function select(name) {
  S.selected = name;
  draw();
}

function selectSegment(seg) {
  S.selectedSegment = seg;
  draw();
  for (const tr of $("width-table").querySelectorAll("tr")) {
    tr.classList.toggle("selected", tr.dataset.segment === seg);
  }
  const input = $("width-" + seg);
  if (input) { input.scrollIntoView({ block: "nearest" }); input.focus(); }
}

function onKey(ev) {
  if (ev.target.tagName === "INPUT") return;
  const step = ev.shiftKey ? 10 : 1;
  const d = { ArrowLeft: [-step, 0], ArrowRight: [step, 0], ArrowUp: [0, -step],
              ArrowDown: [0, step] }[ev.key];
  if (d && S.selected && points()[S.selected]) {
    const p = points()[S.selected];
    points()[S.selected] = [round1(p[0] + d[0]), round1(p[1] + d[1])];
    ev.preventDefault();
    draw();
    scheduleCheck();
  } else if (ev.key === "+" || ev.key === "=") zoomCentre(1.25);
  else if (ev.key === "-") zoomCentre(0.8);
}

// ---------------------------------------------------------------- side panel

function updateJointTable() {
  const body = $("joint-table").tBodies[0];
  const names = visibleJoints(), P = points();
  if (body.rows.length !== names.length || body.dataset.view !== S.view) {
    body.replaceChildren();
    body.dataset.view = S.view;
    for (const n of names) {
      const tr = body.insertRow();
      tr.dataset.joint = n;
      const a = tr.insertCell(); a.textContent = n; a.className = side(n);
      tr.insertCell().className = "uv";
      tr.addEventListener("click", () => select(n));
    }
  }
  for (const tr of body.rows) {
    const p = P[tr.dataset.joint];
    tr.cells[1].textContent = p ? `${p[0].toFixed(1)}, ${p[1].toFixed(1)}` : "missing";
    tr.classList.toggle("selected", tr.dataset.joint === S.selected);
  }
}

function buildWidthTable() {
  const body = $("width-table").tBodies[0];
  body.replaceChildren();
  for (const seg of S.info.segments) {
    const tr = body.insertRow();
    tr.dataset.segment = seg;
    const a = tr.insertCell(); a.textContent = seg; a.className = side(seg);
    const s = S.info.segments.indexOf(seg);
    a.title = `${S.info.joints[S.info.parents[s + 1]]} → ${seg}`;
    const input = document.createElement("input");
    input.type = "number"; input.min = "1"; input.step = "1"; input.id = "width-" + seg;
    input.value = S.widths[seg] != null ? S.widths[seg] : "";
    input.addEventListener("input", () => {
      S.widths[seg] = input.value === "" ? null : Number(input.value);
      draw();
    });
    input.addEventListener("focus", () => { S.selectedSegment = seg; draw(); });
    tr.insertCell().appendChild(input);
  }
}

function updateWidthPlaceholders() {
  for (const seg of S.info.segments) {
    const input = $("width-" + seg);
    if (input) input.placeholder = Math.round(defaultWidth(seg));
  }
}

function syncCalibControls() {
  $("calib-frame").disabled = !S.calibOn;
  $("calib-view").disabled = !S.calibOn;
  if (!S.calibOn && S.view === "calib") setView("main");
}

function setView(view) {
  S.view = view;
  const k = view === "main" ? S.frame : S.calibFrame;
  $("frame-image").setAttribute("href", `frame/${k}.png`);
  $("view-label").textContent = view === "main"
    ? `frame ${k}: the 16 joints`
    : `calibration frame ${k}: neck, r_shoulder, r_elbow, r_wrist`;
  $("calib-view").textContent = view === "main" ? "Show calibration frame" : "Back to the annotated frame";
  if (!points()[S.selected]) S.selected = null;
  draw();
}

function setMessage(kind, text) {
  const m = $("message");
  m.className = kind;
  m.textContent = text;
}

function showWarnings(list) {
  const ul = $("warnings");
  ul.replaceChildren();
  for (const w of list) {
    const li = document.createElement("li");
    li.textContent = w;
    ul.appendChild(li);
  }
}

// ---------------------------------------------------------------- server

async function post(path, body) {
  const resp = await fetch(path, { method: "POST", headers: { "Content-Type": "application/json" },
    body: JSON.stringify(body) });
  let data;
  try { data = await resp.json(); } catch (e) { data = { ok: false, error: `server answered ${resp.status}` }; }
  return data;
}

let checkTimer = null;
function scheduleCheck() {
  clearTimeout(checkTimer);
  checkTimer = setTimeout(check, 400);
}

async function check() {
  const r = await post("api/check", currentInit());
  if (r.ok) {
    setMessage(r.warnings.length ? "info" : "ok",
      r.warnings.length ? "Valid, with warnings:" : "Valid: ready to save.");
    showWarnings(r.warnings);
  } else {
    setMessage("error", r.error);
    showWarnings([]);
  }
  return r;
}

async function save() {
  clearTimeout(checkTimer);
  const r = await post("api/save", currentInit());
  if (r.ok) {
    setMessage("ok", `Saved ${r.path}` + (r.warnings.length ? " (with warnings below)" : ""));
    showWarnings(r.warnings);
  } else {
    setMessage("error", "Not saved: " + r.error);
    showWarnings([]);
  }
  return r;
}

async function autoDetect() {
  setMessage("info", "Detecting…");
  const k = S.view === "main" ? S.frame : S.calibFrame;
  const resp = await fetch(`api/autoinit?frame=${k}`);
  const r = await resp.json();
  if (!r.ok) { setMessage("error", r.error); return; }
  if (S.view === "main") {
    for (const n of S.info.joints) S.joints[n] = r.init.joints[n].slice();
    showWarnings(r.init._warnings || []);
  } else {
    for (const n of S.info.calibration_joints) S.calib[n] = r.init.joints[n].slice();
  }
  setMessage("ok", "Detected: check each joint.");
  draw();
}

// ---------------------------------------------------------------- start

async function main() {
  S.info = await (await fetch("api/state")).json();
  $("frame-image").setAttribute("width", S.info.width);
  $("frame-image").setAttribute("height", S.info.height);
  $("frame").max = S.info.frame_count - 1;
  $("calib-frame").max = S.info.frame_count - 1;
  $("frame-info").textContent =
    `${S.info.video}: ${S.info.width}×${S.info.height}, ${S.info.frame_count} frames; saves to ${S.info.out}`;
  const names = { file: "the existing " + S.info.out, "auto-init": "auto-detection",
                  template: "the template pose" };
  $("source").textContent = "start: " + names[S.info.guess] + (S.info.note ? " — " + S.info.note : "");
  $("guess-auto").disabled = !S.info.autoinit_available;
  if (!S.info.autoinit_available) $("guess-auto").title = "needs the autoinit extra (MediaPipe)";
  applyInit(S.info.init);
  fit();

  const canvas = $("canvas");
  canvas.addEventListener("pointerdown", onPointerDown);
  canvas.addEventListener("pointermove", onPointerMove);
  canvas.addEventListener("pointerup", onPointerUp);
  canvas.addEventListener("pointercancel", onPointerUp);
  canvas.addEventListener("wheel", (ev) => {
    ev.preventDefault();
    const r = canvas.getBoundingClientRect();
    zoomAt(Math.exp(-ev.deltaY * 0.0015), ev.clientX - r.left, ev.clientY - r.top);
  }, { passive: false });
  window.addEventListener("keydown", onKey);
  window.addEventListener("resize", fit);
  $("zoom-in").onclick = () => zoomCentre(1.25);
  $("zoom-out").onclick = () => zoomCentre(0.8);
  $("zoom-fit").onclick = fit;
  $("check").onclick = check;
  $("save").onclick = save;
  $("guess-template").onclick = () => {
    for (const n of S.info.joints) S.joints[n] = S.info.template.joints[n].slice();
    setView("main");
    scheduleCheck();
  };
  $("guess-auto").onclick = autoDetect;
  $("frame").onchange = () => {
    const k = parseInt($("frame").value, 10);
    if (k >= 0 && k < S.info.frame_count) { S.frame = k; setView("main"); }
  };
  $("calib-on").onchange = () => {
    S.calibOn = $("calib-on").checked;
    if (S.calibOn && !S.calibTouched) {  // start from where the joints are now
      for (const n of S.info.calibration_joints) if (S.joints[n]) S.calib[n] = S.joints[n].slice();
    }
    syncCalibControls();
  };
  $("calib-frame").onchange = () => {
    const k = parseInt($("calib-frame").value, 10);
    if (k >= 0 && k < S.info.frame_count) { S.calibFrame = k; if (S.view === "calib") setView("calib"); }
  };
  $("calib-view").onclick = () => setView(S.view === "main" ? "calib" : "main");
  for (const id of ["height-m", "focal-px"]) $(id).addEventListener("change", scheduleCheck);
  window.annotate = { S, currentInit, save, check, ready: true };
  document.body.dataset.ready = "1";
}

main().catch((e) => setMessage("error", "The page could not start: " + e));
