// The live page: reads GET /live (server-sent events, the JSON of the Zenoh keys) and sends
// the REST commands. Plain JavaScript, no build step, no asset from outside the gateway.
"use strict";

const AXES = ["roll", "pitch", "azimuth"];
const $ = (id) => document.getElementById(id);
const fmt = (x, digits = 2) => (x === null || x === undefined || Number.isNaN(x) ? "—" : Number(x).toFixed(digits));
const live = { attitude: null, servo: null, commanded: null, drift: null, health: null, stats: null };
let attitudeCount = 0;
let streamUp = false;

// --- instruments ---------------------------------------------------------------------------

const PX_PER_DEG = 2.0;  // pitch ladder scale in the horizon's 200-unit box

function buildInstruments() {
  const svg = "http://www.w3.org/2000/svg";
  const ladder = $("ladder");
  for (let p = -60; p <= 60; p += 10) {
    if (p === 0) continue;
    const y = -p * PX_PER_DEG;
    const w = p % 20 === 0 ? 30 : 18;
    const line = document.createElementNS(svg, "line");
    Object.entries({ x1: -w, x2: w, y1: y, y2: y, class: "ladder" }).forEach(([k, v]) => line.setAttribute(k, v));
    ladder.appendChild(line);
    if (p % 20 === 0) {
      const t = document.createElementNS(svg, "text");
      Object.entries({ x: w + 4, y: y + 3, class: "ladder-text" }).forEach(([k, v]) => t.setAttribute(k, v));
      t.textContent = String(p);
      ladder.appendChild(t);
    }
  }
  const ticks = $("compass-ticks");
  for (let a = 0; a < 360; a += 10) {
    const long = a % 30 === 0;
    const line = document.createElementNS(svg, "line");
    Object.entries({ x1: 0, x2: 0, y1: -96, y2: long ? -84 : -90, class: "tick", transform: `rotate(${a})` })
      .forEach(([k, v]) => line.setAttribute(k, v));
    ticks.appendChild(line);
    if (a % 90 === 0) {
      const t = document.createElementNS(svg, "text");
      const r = Math.PI * a / 180;
      Object.entries({ x: 68 * Math.sin(r), y: -68 * Math.cos(r) + 5, class: "compass-text" })
        .forEach(([k, v]) => t.setAttribute(k, v));
      t.textContent = { 0: "0", 90: "90", 180: "180", 270: "-90" }[a];
      ticks.appendChild(t);
    }
  }
}

function drawAttitude(att) {
  const [roll, pitch, azimuth] = att.euler_deg;
  $("horizon-ball").setAttribute("transform", `rotate(${-roll}) translate(0 ${pitch * PX_PER_DEG})`);
  $("roll-pointer").setAttribute("transform", `rotate(${-roll})`);
  $("needle").setAttribute("transform", `rotate(${azimuth})`);
  AXES.forEach((axis, i) => {
    $(`att-${axis}`).textContent = fmt(att.euler_deg[i], 2);
    $(`sig-${axis}`).textContent = fmt(att.sigma_deg[i], 3);
    $(`rate-${axis}`).textContent = fmt(att.rate_dps[i], 2);
  });
  $("est-state").textContent = att.estimator_state;
}

// The lock frame (docs/protocol.md §8.1): with a followed azimuth the locked angles are those of
// the platform in ENU turned about Up by the base's heading (gateway/lockframe.py does the same)
const qmul = (a, b) => [
  a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
  a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
  a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
  a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
];
const qaxis = (i, angle) => { const q = [Math.cos(angle / 2), 0, 0, 0]; q[i + 1] = Math.sin(angle / 2); return q; };
const qeuler = (r, p, a) => qmul(qmul(qaxis(0, r), qaxis(1, p)), qaxis(2, a));  // Rx·Ry·Rz
function lockFrameEuler(q, gimbalDeg) {
  const rad = gimbalDeg.map((d) => (d * Math.PI) / 180);
  const g = qeuler(rad[0], rad[1], rad[2]);
  const [w, x, y, z] = qmul(q, [g[0], -g[1], -g[2], -g[3]]);  // the base
  const psi = Math.atan2(2 * (x * y + w * z), 1 - 2 * (y * y + z * z));
  const [hw, hx, hy, hz] = qmul(qaxis(2, -psi), q);
  const r02 = 2 * (hx * hz + hw * hy), r12 = 2 * (hy * hz - hw * hx);
  const r22 = 1 - 2 * (hx * hx + hy * hy), r01 = 2 * (hx * hy - hw * hz);
  const r00 = 1 - 2 * (hy * hy + hz * hz);
  const deg = 180 / Math.PI;
  return [Math.atan2(-r12, r22) * deg, Math.asin(Math.max(-1, Math.min(1, r02))) * deg,
    Math.atan2(-r01, r00) * deg];
}

function drawGimbals() {
  const cmd = live.commanded, servo = live.servo, att = live.attitude;
  $("cmd-mode").textContent = cmd ? `${cmd.mode}${cmd.acked ? "" : " (not acked)"}` : "none";
  $("cmd-ttl").textContent = cmd && cmd.ttl_s ? `ttl ${cmd.ttl_s} s` : "";
  AXES.forEach((axis, i) => {
    const c = cmd ? cmd[axis] : null;
    $(`cmd-${axis}`).textContent = c ? fmt(c.angle_deg, 2) : "—";
    $(`cmdr-${axis}`).textContent = c ? fmt(c.rate_dps, 2) : "—";
    $(`frame-${axis}`).textContent = c ? c.frame : "—";
    let measured = null;
    if (c && c.frame === "lock" && att) {
      measured = cmd.azimuth.frame === "lock" || !servo
        ? att.euler_deg[i] : lockFrameEuler(att.q, servo.gimbal_deg)[i];
    }
    else if (servo) measured = servo.gimbal_deg[i];
    $(`meas-${axis}`).textContent = fmt(measured, 2);
    $(`gim-${axis}`).textContent = servo ? fmt(servo.gimbal_deg[i], 2) : "—";
    $(`gimr-${axis}`).textContent = servo ? fmt(servo.gimbal_rate_dps[i], 2) : "—";
    $(`mot-${axis}`).textContent = servo ? fmt(servo.motor[i], 3) : "—";
  });
  if (servo) {
    const faults = servo.faults && servo.faults.length ? ` (${servo.faults.join(", ")})` : "";
    $("mode").textContent = servo.board_mode + faults;
    $("mode").className = "pill " + (servo.board_mode === "estop" ? "bad" : servo.board_mode === "disarmed" ? "" : "good");
  }
}

function drawDrift(drift) {
  const sigma = drift.sigma_dph || null;  // shown when the estimator reports it
  for (let i = 0; i < 3; i++) {
    $(`drift-${i}`).textContent = fmt(drift.drift_dph[i], 2);
    $(`drift-sig-${i}`).textContent = sigma ? fmt(sigma[i], 2) : "—";
  }
}

function fillTable(table, rows) {
  const body = table.tBodies[0];
  body.replaceChildren(...rows.map(([k, v]) => {
    const tr = document.createElement("tr");
    const th = document.createElement("th"); th.textContent = k;
    const td = document.createElement("td"); td.textContent = v;
    tr.append(th, td);
    return tr;
  }));
}

function drawHealth(h) {
  $("health-ok").textContent = h.ok ? "ok" : "not ok";
  $("health-ok").className = "pill " + (h.ok ? "good" : "bad");
  $("health-reasons").replaceChildren(...h.reasons.map((r) => { const li = document.createElement("li"); li.textContent = r; return li; }));
  fillTable($("health-table"), [
    ["link", `${h.link_up ? "up" : "down"} ${h.link}`],
    ["frames/s", fmt(h.frame_rate_hz, 0)],
    ["CRC errors/s", fmt(h.crc_errors_per_s, 1)],
    ["lost frames/s", fmt(h.lost_frames_per_s, 1)],
    ["last frame age s", fmt(h.last_frame_age_s, 3)],
    ["estimator", h.estimator_state],
    ["board", `${h.board_mode}${h.board_faults.length ? " " + h.board_faults.join(", ") : ""}`],
  ]);
}

function drawStats(s) {
  const sum = (o, key) => Object.values(o).reduce((a, c) => a + (c[key] || 0), 0);
  fillTable($("counter-table"), [
    ["uptime s", fmt(s.uptime_s, 0)],
    ["frames ok", s.decoder.frames_ok],
    ["CRC errors", s.decoder.crc_errors],
    ["frames lost", s.decoder.frames_lost],
    ["samples", s.pipeline.samples],
    ["estimates", s.pipeline.estimates],
    ["published (zenoh)", sum(s.publishers, "published")],
    ["dropped (queues)", sum(s.publishers, "dropped")],
    ["commands acked", s.commands.acked],
    ["commands failed", s.commands.failed],
  ]);
}

// --- the stream ----------------------------------------------------------------------------

function handleEvent(name, data) {
  if (name === "hello") { $("device").textContent = data.device; return; }
  if (!(name in live)) return;
  live[name] = data;
  if (name === "attitude" && data) { attitudeCount++; drawAttitude(data); drawGimbals(); }
  else if (name === "servo" || name === "commanded") drawGimbals();
  else if (name === "drift" && data) drawDrift(data);
  else if (name === "health" && data) drawHealth(data);
  else if (name === "stats" && data) drawStats(data);
}

function setLink(up, text) {
  streamUp = up;
  $("link").textContent = text;
  $("link").className = "pill " + (up ? "good" : "bad");
}

async function stream() {
  for (;;) {
    try {
      const response = await fetch("/live", { headers: authHeaders(), cache: "no-store" });
      if (!response.ok) throw new Error(`GET /live: ${response.status}`);
      setLink(true, "live");
      const reader = response.body.pipeThrough(new TextDecoderStream()).getReader();
      let buffer = "";
      for (;;) {
        const { value, done } = await reader.read();
        if (done) break;
        buffer += value;
        let cut;
        while ((cut = buffer.indexOf("\n\n")) >= 0) {
          const block = buffer.slice(0, cut);
          buffer = buffer.slice(cut + 2);
          let name = "message", data = "";
          for (const line of block.split("\n")) {
            if (line.startsWith("event: ")) name = line.slice(7);
            else if (line.startsWith("data: ")) data += line.slice(6);
          }
          if (data) handleEvent(name, JSON.parse(data));
        }
      }
      setLink(false, "stream ended");
    } catch (err) {
      setLink(false, "disconnected");
    }
    await new Promise((r) => setTimeout(r, 1000));
  }
}

setInterval(() => {
  $("rate").textContent = `${attitudeCount} Hz`;
  $("rate").dataset.hz = String(attitudeCount);
  attitudeCount = 0;
}, 1000);

// --- commands ------------------------------------------------------------------------------

function token() { return sessionStorage.getItem("stabplat-token") || ""; }
function authHeaders() { return token() ? { Authorization: `Bearer ${token()}` } : {}; }

function askToken() {
  return new Promise((resolve) => {
    const dialog = $("token-dialog");
    $("token-input").value = token();
    dialog.onclose = () => {
      if (dialog.returnValue === "ok") {
        sessionStorage.setItem("stabplat-token", $("token-input").value.trim());
        resolve(true);
      } else resolve(false);
    };
    dialog.showModal();
  });
}

function say(text, ok) {
  const msg = $("message");
  msg.textContent = text;
  msg.className = "small " + (ok ? "good-text" : "bad-text");
}

function detailOf(body) {
  if (!body || body.detail === undefined) return "";
  if (typeof body.detail === "string") return body.detail;
  return body.detail.map((d) => `${(d.loc || []).slice(1).join(".")}: ${d.msg}`).join("; ");
}

async function command(method, path, body, label) {
  say(`${label}: sending`, true);
  for (let attempt = 0; attempt < 2; attempt++) {
    let response;
    try {
      response = await fetch(path, {
        method, body: JSON.stringify(body),
        headers: { "Content-Type": "application/json", ...authHeaders() },
      });
    } catch (err) { say(`${label}: ${err}`, false); return false; }
    if (response.status === 401 && attempt === 0 && await askToken()) continue;
    const data = await response.json().catch(() => null);
    if (response.ok) { say(`${label}: ok`, true); return true; }
    say(`${label} refused (${response.status}): ${detailOf(data) || response.statusText}`, false);
    return false;
  }
  return false;
}

function buildForm() {
  const body = $("setpoint-axes");
  for (const axis of AXES) {
    const tr = document.createElement("tr");
    tr.innerHTML = `<th>${axis}</th>
      <td><input name="${axis}-angle" type="number" step="any" placeholder="keep"></td>
      <td><input name="${axis}-rate" type="number" step="any" placeholder="keep"></td>
      <td><select name="${axis}-frame"><option value="">keep</option><option>lock</option><option>follow</option></select></td>`;
    body.appendChild(tr);
  }
  $("setpoint-form").addEventListener("submit", (ev) => {
    ev.preventDefault();
    const f = new FormData(ev.target);
    const request = { mode: f.get("mode") };
    for (const axis of AXES) {
      const target = {};
      const angle = f.get(`${axis}-angle`), rate = f.get(`${axis}-rate`), frame = f.get(`${axis}-frame`);
      if (angle !== "") target.angle_deg = Number(angle);
      if (rate !== "") target.rate_dps = Number(rate);
      if (frame) target.frame = frame;
      if (Object.keys(target).length) request[axis] = target;
    }
    if (f.get("ttl_s") !== "") request.ttl_s = Number(f.get("ttl_s"));
    command("PUT", "/setpoint", request, "setpoint");
  });
  document.querySelectorAll("button[data-action]").forEach((b) =>
    b.addEventListener("click", () => command("POST", "/mode", { action: b.dataset.action }, b.dataset.action)));
  $("estop").addEventListener("click", () => command("POST", "/mode", { action: "emergency_stop" }, "emergency stop"));
  $("token-button").addEventListener("click", askToken);
}

buildInstruments();
buildForm();
stream();
