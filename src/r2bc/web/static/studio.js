// r2bc studio page: draws the world from the server's state, reads a gamepad / the keyboard / a touch stick,
// and sends the person's input. The simulation runs on the server; this page only shows it and feeds it.
"use strict";

const $ = (id) => document.getElementById(id);
const canvas = $("world"), ctx = canvas.getContext("2d");
const chart = $("chart"), chartCtx = chart.getContext("2d");

const S = {
  hello: null, card: null, plan: null, attempt: null, geometry: null, view: [-1.25, 1.25, -1.25, 1.25],
  prev: null, cur: null, curAt: 0, period: 100, tick: 0, timeLeft: null, lidar: null, showLidar: false,
  obs: null, intervention: null, replay: null, controls: null, selected: 0, hold: false, scores: [],
  episodes: [], paused: false, connected: false, viewName: "teach", driving: true, refused: false,
};
// measurements a benchmark or a curious person can read: window.r2bc.stats
const stats = { latencies: [], frames: [], frameWork: [], states: 0, sent: 0 };  // frameWork: ms of script per frame
window.r2bc = { stats, state: S };

// ---------------------------------------------------------------------------------------------- socket ----
let ws = null, seq = 0;
const sentAt = new Map();  // input seq -> performance.now() when sent
let measuredUpTo = 0;

function connect() {
  ws = new WebSocket(`ws://${location.host}/ws`);
  ws.onopen = () => { S.connected = true; setConnection(true); };
  ws.onclose = () => { S.connected = false; setConnection(false); retry(); };
  ws.onmessage = (event) => onMessage(JSON.parse(event.data));
}
async function retry() {
  // the server is down (retry every second, a restart keeps the session's link) or it refuses this page's
  // token (another session's link): then retrying cannot help, so stop and say what to do
  let status = 0;
  try { status = (await fetch("/alive", { cache: "no-store" })).status; } catch (e) { status = 0; }
  if (status === 403) {
    S.refused = true;
    showCard("This page belongs to another session",
      `Open the link that <code>r2bc ${deploying() ? "deploy" : "teach"}</code> printed in the terminal ` +
      "(it carries this session's token), and close this tab.");
    $("connection").textContent = "refused: open the printed link"; return;
  }
  setTimeout(connect, 1000);
}
function send(msg) { if (ws && ws.readyState === WebSocket.OPEN) ws.send(JSON.stringify(msg)); }
function setConnection(ok) {
  const el = $("connection");
  el.textContent = ok ? "connected" : "offline: reconnecting…";
  el.className = ok ? "good" : "bad";
  if (!ok) showCard("The studio is not reachable", deploying() ? "r2bc deploy has stopped (every robot was sent zeros)." :
    window.top !== window ? "This part of the study has stopped; the study's page says what comes next." :
    "It may have been stopped: rerun r2bc teach with the same session to resume.");
}

function onMessage(msg) {
  switch (msg.type) {
    case "hello":
      S.hello = msg; S.controls = msg.controls; S.period = 1000 * msg.dt / (msg.speed > 0 ? msg.speed : 1);
      $("task").textContent = `${msg.task} · ${msg.mode}${msg.turns && msg.turns !== "round-robin" ? ` · turns: ${msg.turns}` : ""}` +
        `${msg.teachers > 1 ? ` · ${msg.teachers} teachers` : ""} · ${msg.session}`;
      if (msg.mode === "deploy") deployLayout();
      if (msg.views) document.querySelectorAll("#views button").forEach((b) => { if (!msg.views.includes(b.dataset.view)) b.hidden = true; });
      progress(msg); buildHelp(); break;
    case "card":
      if (msg.phase === "countdown" && msg.attempt != null && msg.attempt !== S.attempt && !deploying()) {
        S.attempt = msg.attempt; S.tick = 0;  // the next episode: what the stick holds now drives its first tick
      }
      onCard(msg); progress(msg); break;
    case "pong": onPong(msg); break;
    case "role": setRole(msg.driving); break;
    case "episode_start":
      sentAt.clear(); measuredUpTo = seq;  // inputs sent before the episode were never meant to be applied
      S.attempt = msg.attempt; S.plan = msg.plan; S.geometry = msg.geometry; S.view = msg.view;
      S.prev = S.cur = msg.poses; S.curAt = performance.now(); S.obs = msg.obs; S.tick = msg.tick; S.replay = null;
      break;
    case "state":
      if (msg.attempt !== S.attempt) break;
      stats.states++;
      S.prev = S.cur; S.cur = msg.poses; S.curAt = performance.now(); S.tick = msg.tick; S.obs = msg.obs;
      S.timeLeft = msg.time_left; S.lidar = msg.lidar || null; S.intervention = msg.intervention || null;
      measure(msg.applied_seq);
      if (S.intervention) {
        showBudget(S.intervention);
        const iv = S.intervention;  // Shift still held after a takeover ended: it takes over only when pressed again
        setHTML("controlled", iv.active ? agentLabel(iv.robot) + " (taken over)" :
          S.hold && iv.left > 0 ? "nobody: release RB / Shift and press it again to take over" :
          S.hold ? "nobody: no takeovers left in this episode" : "nobody (take over with RB / Shift)");
      }
      break;
    case "episode_end":
      progress(msg); S.timeLeft = null;  // the time bar is the next episode's, not the last one's end
      if (deploying()) {
        S.lastEnd = `Last deployment: ${msg.reason}; cumulative reward ${msg.return.toFixed(2)}; logged.`;
        toast(S.lastEnd); break;
      }
      S.lastEnd = msg.kept ? `Last episode saved (return ${msg.return.toFixed(2)}${msg.success ? ", goal reached" : ""}).` :
        `Last episode discarded: ${msg.reason}.`;
      toast(msg.kept ? `Saved: return ${msg.return.toFixed(2)}${msg.success ? ", success" : ""}` : `Discarded: ${msg.reason}`);
      break;
    case "refit": progress(msg); toast(`Policies refit (v${msg.version}, ${msg.seconds.toFixed(1)} s)`); break;
    case "score": progress(msg); break;
    case "controls": S.controls = msg.controls; buildHelp(); break;
    case "replay": startReplay(msg); break;
    case "error": toast(msg.message, 4000); break;
  }
}

// one page drives a session; any other page watches (the server refuses what it would send that acts)
function setRole(driving) {
  const changed = S.driving !== driving;
  S.driving = driving;
  if (changed && S.card && !S.replay) onCard(S.card);  // the card says who drives
  $("viewer").hidden = driving;
  document.body.classList.toggle("viewer", !driving);
}
$("take-control").onclick = () => send({ type: "take_control" });

// the link's round trip, measured every second: a slow network is said as such (not as a missing controller)
function ping() { send({ type: "ping", sent: performance.now() }); }
setInterval(ping, 1000);
function onPong(msg) {
  S.rtt = performance.now() - msg.sent;
  const slow = S.rtt > ((S.hello && S.hello.slow_link_ms) || 150);
  const el = $("network");
  setHTML("network", slow ? `<b>slow network</b>: ${Math.round(S.rtt)} ms round trip — your inputs reach the robots ` +
    "late (r2bc pairs each with the state you saw)" : `${Math.round(S.rtt)} ms round trip`);
  el.className = slow ? "bad" : "";
  const conn = $("connection");  // a pong came back: connected
  conn.textContent = slow ? `connected · slow network (${Math.round(S.rtt)} ms)` : "connected";
  conn.className = slow ? "bad" : "good";
}

function measure(appliedSeq) {
  // input -> applied: from sending an input to the first state showing it (or a newer one) applied
  if (appliedSeq == null || appliedSeq <= measuredUpTo) return;
  const now = performance.now();
  for (let s = measuredUpTo + 1; s <= appliedSeq; s++) {
    if (sentAt.has(s)) { stats.latencies.push(now - sentAt.get(s)); sentAt.delete(s); }
  }
  measuredUpTo = appliedSeq;
  if (stats.latencies.length > 20000) stats.latencies.splice(0, 10000);
}

// ---------------------------------------------------------------------------------------------- status ----
function agentLabel(i) {
  const a = S.hello.agents[i];
  return `<span class="swatch" style="background:${a.color}"></span>robot ${i + 1} (${a.name})`;
}

// r2bc deploy --studio: the same page over exported policies driving robots; the person is the supervisor
const deploying = () => S.hello && S.hello.mode === "deploy";
function deployLayout() {
  document.querySelector('#views button[data-view="teach"]').hidden = true;
  const label = (id, text) => { $(id).previousElementSibling.textContent = text; };
  label("round", "Deployment"); label("controlled", "You drive"); label("demos", "Logged runs");
  label("version", "Weights"); label("refit", "Last run");
  document.querySelector("#chart").parentElement.hidden = true;
  $("replay-panel").querySelector("h2").textContent = "Logged deployments";
}

function progress(msg) {
  if (!S.hello || msg.demos === undefined) return;
  $("demos").textContent = deploying() ? String(msg.demos) : `${msg.demos} (${S.hello.mode})`;
  $("version").textContent = deploying() ? msg.policy_version : `v${msg.policy_version}`;
  $("refit").textContent = msg.refit;
  $("per-agent").innerHTML = msg.demos_per_agent.map((n, i) =>
    `<span>${agentLabel(i)}: ${n}</span>`).join("");
  S.scores = msg.scores || S.scores; S.episodes = msg.episodes || S.episodes;
  drawChart(); listEpisodes();
}

function onCard(card) {
  S.card = card; S.plan = card.plan; S.paused = card.phase === "paused"; S.viewName = card.view;
  document.querySelectorAll("#views button").forEach((b) => b.classList.toggle("active", b.dataset.view === card.view));
  $("intervention-panel").hidden = card.view !== "watch";
  $("replay-panel").hidden = card.view !== "replay";
  $("round").textContent = deploying() ? `run ${card.plan.index + 1}` : card.view === "replay" ? "replaying" :
    card.plan.kind === "watch" ? `watching (episode ${card.plan.index + 1})` : card.plan.round + 1;
  $("controlled").innerHTML = S.driving === false ? "nobody: this page watches" :
    card.plan.drives.length ? card.plan.drives.map(agentLabel).join(", ") :
    (card.plan.kind === "watch" ? "nobody (take over with RB / Shift)" : "–");
  if (card.view === "replay" && !S.replay) {
    showCard("Replay", "Choose a recorded episode on the right.");
    return;
  }
  if (card.preview && !S.replay) {  // the next episode's start: your robot and its goal before it begins
    S.geometry = card.preview.geometry; S.view = card.preview.view; S.prev = S.cur = card.preview.poses;
    S.intervention = null; S.lidar = null; S.timeLeft = null;
  }
  const last = S.lastEnd ? `<br><small>${S.lastEnd}</small>` : "";
  const press = touchUI() ? "Tap <b>A start</b> (under the arena)" : "Press A (or Space)";
  const seats = seatsLine(card) + needBars(card);
  const start = press + (deploying() ? " to start the robots" : " to start") + seats + last;
  if (seats && S.driving && card.plan.kind === "demonstration" && !card.plan.drives.length &&
      ["ready", "countdown"].includes(card.phase)) {  // several teachers: this seat's robot rests this episode
    showCard(card.title, "Your seat sits this episode out: the other teachers drive, the rest of the team acts." + seats);
    return;
  }
  if (S.driving === false && ["ready", "countdown"].includes(card.phase)) {  // a watching tab neither controls nor starts
    const who = card.plan.drives.length ? card.plan.drives.map((i) => `robot ${i + 1}`).join(", ") : "the team";
    showCard(`Another page drives ${who}`, "This page watches. Press <b>Take control</b> above to drive from here.");
    return;
  }
  if (card.phase === "ready" && missingGamepads()) showCard(card.title, missingGamepads(), controlsFor(card.plan));
  else if (card.phase === "ready") showCard(card.title, start, controlsFor(card.plan));
  else if (card.phase === "countdown") showCard(card.title, "Get ready…", controlsFor(card.plan), card.countdown);
  else if (card.phase === "waiting for refit") showCard(card.title, "The team is being refit on your demonstrations…");
  else if (card.phase === "paused") showCard(`Paused: ${card.pause_reason || ""}`, touchUI() ?
    "Tap <b>A start</b> to go on · <b>B redo</b> to redo this episode" : "Press A (or Space) to go on · B (Backspace) to redo this episode");
  else if (card.phase === "done") showCard(card.title, "The session is complete.");
  else hideCard();
}

// the uncertainty turn rule (r2bc teach --turns uncertainty): why this robot — every robot's need as a bar
function needBars(card) {
  const need = card.plan && card.plan.need;
  if (!need || !need.length) return "";
  const top = Math.max(...need) || 1, chosen = card.plan.drives[0];
  return '<div class="needs"><small>how unsure the team is of each robot (the ensemble\'s disagreement):</small>' +
    need.map((v, i) => `<div class="need${i === chosen ? " chosen" : ""}"><span>${agentLabel(i)}</span>` +
      `<i style="width:${Math.round(100 * v / top)}%;background:${S.hello.agents[i].color}"></i>` +
      `<b>${i === chosen ? "◀ next" : ""}</b></div>`).join("") + "</div>";
}

// several teachers (r2bc teach --teachers K): every seat's robot this episode, and who is ready
function seatsLine(card) {
  const seats = (card.seats || []).filter((x) => x.agent >= 0);
  if (!seats.length) return "";
  return "<br><small>" + seats.map((x) => `seat ${x.seat + 1}${x.seat === card.seat ? " (you)" : ""}: ` +
    `${agentLabel(x.agent)}, ${!x.page ? "no page yet" : x.ready ? "ready" : "waiting for A"}`).join(" · ") + "</small>";
}

// a phone or tablet: the on-screen stick and buttons are shown (setupTouch)
const touchUI = () => !$("touch").hidden;
const keyNames = (k) => k.every((c) => c.startsWith("Arrow")) ? "arrows" : k.map((c) => c.replace("Key", "")).join("");
function robotControls(i) {  // joint mode: what drives robot i, short enough to draw beside it
  const st = S.controls.sticks[i] || [0, 0, 1], keys = S.controls.keys[i] || [];
  return `${keys.length ? keyNames(keys) + " · " : ""}pad ${st[0] + 1} ${st[1] < 2 ? "left" : "right"}`;
}
// Agents that differ (VMAS's diff_drive) each have their own layout and number of actions; the page sends every
// agent's actions padded to the task's widest (action_dim), the padding 0.
const layoutOf = (i) => (S.hello.controls_layouts || [])[i] || S.hello.controls_layout;
const sizeOf = (i) => (S.hello.action_sizes || [])[i] || 2;
function controlsFor(plan) {
  if (!S.hello || !S.controls) return "";
  const robot = plan.kind === "watch" ? S.selected : plan.drives[0];
  const forwardTurn = layoutOf(robot) === "forward-turn";
  const how = (forwardTurn ? "up drives forward, left and right turn" : "push the robot (up is up on the screen)") +
    (sizeOf(robot) > 2 ? "; Q and E (or the right stick) turn it in place" : "");
  if (plan.kind === "watch") return touchUI() ? "Choose the robot with the d-pad of a gamepad; touch and hold the on-screen stick to drive it." :
    "Select a robot with Tab or the d-pad; hold RB or Shift to drive it.";
  if (plan.drives.length === 1) return touchUI() ? `The on-screen stick under the arena: ${how}.` :
    `Left stick, WASD or the arrow keys: ${how}.`;
  const lines = plan.drives.map((i) => `${agentLabel(i)}: ${robotControls(i).replace("·", "or").replace("arrows", "the arrow keys")} stick`);
  if (touchUI()) lines.unshift("<b>The on-screen stick drives one robot: joint demonstrations need gamepads or a keyboard.</b>");
  else if (plan.drives.length > 2) lines.push("<small>Two key clusters take both hands: for three robots or more use two " +
    "gamepads (each has two sticks), or a gamepad and WASD.</small>");
  return lines.join("<br>");
}

function showCard(title, sub, keys = "", countdown = null) {
  $("card").classList.remove("hidden");
  $("card-title").innerHTML = title;
  $("card-sub").innerHTML = sub || "";
  $("card-keys").innerHTML = keys || "";
  $("card-countdown").textContent = countdown == null ? "" : Math.max(1, Math.ceil(countdown));
}
function hideCard() { $("card").classList.add("hidden"); }

let toastTimer = null;
function toast(text, ms = 2200) {
  const el = $("toast"); el.textContent = text; el.classList.add("show");
  clearTimeout(toastTimer); toastTimer = setTimeout(() => el.classList.remove("show"), ms);
}

function showBudget(it) {
  const sec = S.hello.intervention_seconds;
  const active = it.active ? `driving ${agentLabel(it.robot)}: ${it.seconds_left.toFixed(1)} s left` :
    `selected ${agentLabel(it.selected)} (Tab / d-pad to change)`;
  $("budget").innerHTML = `${it.left} of ${it.of} takeovers left (${sec} s each)<br>${active}` +
    `<div style="height:0.6em;background:#e9e9e4;border-radius:0.3em;margin-top:0.3em">` +
    `<div style="height:100%;border-radius:0.3em;background:#D55E00;width:${it.active ? 100 * it.seconds_left / sec : 0}%"></div></div>`;
}

function listEpisodes() {
  const ol = $("episodes");
  ol.innerHTML = "";
  S.episodes.forEach((ep) => {
    const li = document.createElement("li");
    li.innerHTML = ep.kind === "deployment" ?
      `deployment ${ep.index + 1}: ${ep.agents.length ? "took over " + ep.agents.map((i) => agentLabel(i)).join(", ") : "no takeover"} · reward ${ep.return.toFixed(2)}` :
      `demonstration ${ep.index + 1}: ${ep.agents.map((i) => agentLabel(i)).join(", ")} · return ${ep.return.toFixed(2)}`;
    li.onclick = () => send({ type: "replay", kind: ep.kind, index: ep.index });
    ol.appendChild(li);
  });
}

function drawChart() {
  const w = chart.width, h = chart.height, pad = 28;
  chartCtx.clearRect(0, 0, w, h);
  const pts = S.scores.filter((p) => p.normalized_score !== null);  // null: the task gives no normalized score
  const maxX = Math.max(3, ...pts.map((p) => p.demos));
  const lo = Math.min(0, ...pts.map((p) => p.normalized_score)), hi = Math.max(1.05, ...pts.map((p) => p.normalized_score));
  const X = (d) => pad + (w - pad - 8) * d / maxX, Y = (v) => h - pad - (h - pad - 8) * (v - lo) / (hi - lo);
  chartCtx.strokeStyle = "#bbb"; chartCtx.lineWidth = 1; chartCtx.font = "11px system-ui"; chartCtx.fillStyle = "#666";
  for (const v of [0, 1]) {
    chartCtx.setLineDash(v === 1 ? [4, 3] : []); chartCtx.beginPath();
    chartCtx.moveTo(pad, Y(v)); chartCtx.lineTo(w - 8, Y(v)); chartCtx.stroke();
    chartCtx.fillText(v === 1 ? "expert 1" : "random 0", pad + 2, Y(v) - 3);
  }
  chartCtx.setLineDash([]);
  if (lo < 0) {  // a score under random's: the band below 0, named
    chartCtx.fillStyle = "rgba(213, 94, 0, 0.08)"; chartCtx.fillRect(pad, Y(0), w - 8 - pad, Y(lo) - Y(0));
    chartCtx.fillStyle = "#8c1d10"; chartCtx.fillText("below 0: worse than random", pad + 2, Y(lo) - 3);
    chartCtx.fillStyle = "#666";
  }
  chartCtx.fillText("demonstrations", w / 2 - 40, h - 6);
  chartCtx.fillText(String(maxX), w - 24, h - pad + 14);
  if (!pts.length) {
    const none = S.scores.length ? "no normalized score: the expert returns what random does" : "no refit scored yet";
    chartCtx.fillText(none, w / 2 - (S.scores.length ? 140 : 50), h / 2); return;
  }
  chartCtx.strokeStyle = "#0072B2"; chartCtx.fillStyle = "#0072B2"; chartCtx.lineWidth = 2; chartCtx.beginPath();
  pts.forEach((p, i) => (i ? chartCtx.lineTo : chartCtx.moveTo).call(chartCtx, X(p.demos), Y(p.normalized_score)));
  chartCtx.stroke();
  pts.forEach((p) => { chartCtx.beginPath(); chartCtx.arc(X(p.demos), Y(p.normalized_score), 3, 0, 2 * Math.PI); chartCtx.fill(); });
  const last = pts[pts.length - 1];
  chartCtx.fillText(last.normalized_score.toFixed(2), X(last.demos) - 30, Y(last.normalized_score) - 6);
}

// ---------------------------------------------------------------------------------------------- drawing ---
let shown = null;  // the view box actually drawn: the task's, widened smoothly to keep every body in sight
function viewBox(geometry, posesNow) {
  let [x0, x1, y0, y1] = S.view;
  if (geometry && posesNow) {
    geometry.forEach((g, i) => {  // every body whole on the screen, whatever its heading (a box's half diagonal)
      const reach = g.shape === "sphere" ? g.radius : g.shape === "box" ? Math.hypot(g.length, g.width) / 2 :
        (g.length || 0) / 2;
      if (g.shape !== "sphere" && reach > 1) return;  // long walls and lines: the arena itself, not a body in it
      const [x, y] = posesNow[i], m = reach + 0.08;
      x0 = Math.min(x0, x - m); x1 = Math.max(x1, x + m); y0 = Math.min(y0, y - m); y1 = Math.max(y1, y + m);
    });
  }
  const target = [Math.max(x0, -20), Math.min(x1, 20), Math.max(y0, -20), Math.min(y1, 20)];
  // widen quickly (a robot leaving the view), narrow slowly (no jumps when it comes back)
  shown = shown ? shown.map((v, k) => {
    const widening = k % 2 === 0 ? target[k] < v : target[k] > v;
    return v + (target[k] - v) * (widening ? 0.3 : 0.04);
  }) : target;
  const cx = (shown[0] + shown[1]) / 2, cy = (shown[2] + shown[3]) / 2;
  const half = Math.max(shown[1] - shown[0], shown[3] - shown[2]) / 2;
  return [cx - half, cx + half, cy - half, cy + half];
}

function worldToCanvas(box) {
  const [x0, x1, y0, y1] = box, size = canvas.width;
  const scale = size / Math.max(x1 - x0, y1 - y0);
  return { scale, X: (x) => (x - x0) * scale, Y: (y) => size - (y - y0) * scale };
}

function interpolated() {
  if (S.replay) return replayPoses();
  if (!S.cur) return null;
  const a = Math.min(1, (performance.now() - S.curAt) / S.period);
  return S.cur.map((p, i) => {
    const q = S.prev ? S.prev[i] : p;
    return [q[0] + (p[0] - q[0]) * a, q[1] + (p[1] - q[1]) * a, q[2] + (p[2] - q[2]) * a];
  });
}

// the card's text keeps clear of your robot and its goal: at the top when they are in the lower half, at the
// bottom when they are in the upper half, split to both edges otherwise
function placeCard(ys) {
  const card = $("card");
  if (card.classList.contains("hidden") || !ys.length) return;
  const where = ys.every((y) => y > 0.5) ? "flex-start" : ys.every((y) => y < 0.5) ? "flex-end" : "space-between";
  if (card.style.justifyContent !== where) card.style.justifyContent = where;
}

function draw() {
  const w = canvas.width;
  ctx.clearRect(0, 0, w, w);
  const geometry = S.replay ? S.replay.geometry : S.geometry;
  const posesNow = interpolated();
  const box = viewBox(geometry, posesNow);
  const { scale, X, Y } = worldToCanvas(box);
  ctx.strokeStyle = "#eeeee8"; ctx.lineWidth = 1;  // a grid every 0.25 units (every unit when zoomed out)
  const step = box[1] - box[0] > 5 ? 1 : 0.25;
  for (let v = Math.floor(box[0] / step) * step; v <= box[1]; v += step) {
    ctx.beginPath(); ctx.moveTo(X(v), 0); ctx.lineTo(X(v), w); ctx.stroke();
  }
  for (let v = Math.floor(box[2] / step) * step; v <= box[3]; v += step) {
    ctx.beginPath(); ctx.moveTo(0, Y(v)); ctx.lineTo(w, Y(v)); ctx.stroke();
  }
  if (!geometry || !posesNow) return;
  const plan = S.replay ? { drives: S.replay.record.agents } : S.plan || { drives: [] };
  const controlled = new Set(S.driving === false ? [] : plan.drives || []);  // a watching tab drives nothing
  if (S.intervention && S.intervention.active) controlled.add(S.intervention.robot);
  const selected = S.plan && S.plan.kind === "watch" && !S.replay && !(S.intervention && S.intervention.active) ?
    (S.intervention ? S.intervention.selected : S.selected) : null;
  placeCard(geometry.map((g, i) => (controlled.has(g.agent) || controlled.has(g.goal_of)) ? Y(posesNow[i][1]) / w : null)
    .filter((v) => v !== null));
  // landmarks first (goals under agents), then agents
  const order = geometry.map((g, i) => i).sort((a, b) => (geometry[a].agent !== undefined) - (geometry[b].agent !== undefined));
  for (const i of order) {
    const g = geometry[i], [x, y, rot] = posesNow[i];
    ctx.save(); ctx.translate(X(x), Y(y)); ctx.rotate(-rot);
    if (g.shape === "sphere") {
      const r = Math.max(2.5, g.radius * scale);
      ctx.beginPath(); ctx.arc(0, 0, r, 0, 2 * Math.PI);
      if (g.agent !== undefined) {
        ctx.fillStyle = g.color; ctx.fill();
        if (S.hello && layoutOf(g.agent) === "forward-turn") {  // a differential-drive robot: its heading
          ctx.beginPath(); ctx.moveTo(0, 0); ctx.lineTo(r * 1.6, 0); ctx.lineWidth = 3; ctx.strokeStyle = "#1d1d1f"; ctx.stroke();
        }
        if (g.agent === selected) {  // watch mode: the robot RB / Shift would take over
          ctx.beginPath(); ctx.arc(0, 0, r + 7, 0, 2 * Math.PI); ctx.setLineDash([6, 4]); ctx.lineWidth = 2.5;
          ctx.strokeStyle = "#1d1d1f"; ctx.stroke(); ctx.setLineDash([]);
          ctx.save(); ctx.rotate(rot); ctx.fillStyle = "#1d1d1f"; ctx.font = "bold 12px system-ui"; ctx.textAlign = "center";
          ctx.fillText("selected (hold RB / Shift)", 0, -r - 14); ctx.restore();
        }
        if (controlled.has(g.agent)) {  // the robot you drive: a thick ring, a pulsing halo and "you"
          const pulse = 4 + 3 * Math.sin(performance.now() / 180);
          ctx.lineWidth = 4; ctx.strokeStyle = "#1d1d1f"; ctx.stroke();
          ctx.beginPath(); ctx.arc(0, 0, r + 6 + pulse, 0, 2 * Math.PI); ctx.lineWidth = 2; ctx.strokeStyle = g.color; ctx.stroke();
          ctx.save(); ctx.rotate(rot); ctx.fillStyle = "#1d1d1f"; ctx.font = "bold 13px system-ui"; ctx.textAlign = "center";
          const joint = controlled.size > 1 && !S.replay && S.controls && plan.kind !== "watch";
          const text = joint ? robotControls(g.agent) : "you", half = ctx.measureText(text).width / 2 + 4;
          // kept inside the canvas near its edges
          const dx = Math.min(Math.max(X(x), half), w - half) - X(x);
          ctx.fillText(text, dx, -r - 14); ctx.restore();
        }
        ctx.rotate(rot);
        ctx.fillStyle = "white"; ctx.font = `bold ${Math.max(10, Math.min(18, r))}px system-ui`;
        ctx.textAlign = "center"; ctx.textBaseline = "middle";
        if (r >= 8) ctx.fillText(String(g.agent + 1), 0, 1);
        else { ctx.fillStyle = "#1d1d1f"; ctx.fillText(String(g.agent + 1), r + 8, -r - 6); }
      } else if (!g.collide) {  // a goal: a target ring in its agent's colour
        ctx.lineWidth = 3; ctx.strokeStyle = g.color; ctx.setLineDash([5, 3]); ctx.stroke(); ctx.setLineDash([]);
        ctx.beginPath(); ctx.arc(0, 0, Math.max(2, r * 0.35), 0, 2 * Math.PI); ctx.fillStyle = g.color; ctx.fill();
        if (g.goal_of !== undefined && controlled.has(g.goal_of)) {  // say what the ring is
          ctx.rotate(rot); ctx.fillStyle = "#1d1d1f"; ctx.font = "bold 12px system-ui"; ctx.textAlign = "center";
          ctx.fillText(controlled.size > 1 ? `goal of ${g.goal_of + 1}` : "your goal", 0, -r - 8);
        }
      } else { ctx.fillStyle = g.color; ctx.fill(); ctx.lineWidth = 1.5; ctx.strokeStyle = "#333"; ctx.stroke(); }
    } else if (g.shape === "box") {
      const l = g.length * scale, h = g.width * scale;
      ctx.fillStyle = g.color; ctx.fillRect(-l / 2, -h / 2, l, h); ctx.strokeStyle = "#333"; ctx.lineWidth = 1.5; ctx.strokeRect(-l / 2, -h / 2, l, h);
    } else if (g.shape === "line") {
      const l = g.length * scale;
      ctx.beginPath(); ctx.moveTo(-l / 2, 0); ctx.lineTo(l / 2, 0); ctx.lineWidth = g.collide ? 4 : 2; ctx.strokeStyle = g.color; ctx.stroke();
    }
    ctx.restore();
  }
  if (S.showLidar && S.lidar && plan.drives && plan.drives.length === 1 && !S.replay) {
    const a = geometry.findIndex((g) => g.agent === plan.drives[0]), [x, y] = posesNow[a];
    ctx.strokeStyle = "rgba(213, 94, 0, 0.55)"; ctx.lineWidth = 1.5;
    S.lidar.forEach((d, k) => {
      const ang = 2 * Math.PI * k / S.lidar.length;
      ctx.beginPath(); ctx.moveTo(X(x), Y(y)); ctx.lineTo(X(x + d * Math.cos(ang)), Y(y + d * Math.sin(ang))); ctx.stroke();
    });
  }
  const total = S.hello ? S.hello.horizon * S.hello.dt : 10;
  const left = S.replay ? total - S.replay.frame * S.replay.dt : S.timeLeft;
  if (left != null) {
    const width = `${(100 * Math.max(0, left) / total).toFixed(1)}%`;
    if ($("timefill").style.width !== width) $("timefill").style.width = width;
    setText("timetext", `${Math.max(0, left).toFixed(1)} s left`);
  } else {  // between episodes: the next one's full time, not the last one's end
    if ($("timefill").style.width !== "100%") $("timefill").style.width = "100%";
    setText("timetext", "");
  }
}

// replay: the server re-simulates a recorded episode and sends all its frames; the page plays them
function startReplay(msg) {
  S.replay = { ...msg, startedAt: performance.now(), frame: 0 };
  hideCard(); toast(`Replaying ${msg.kind === "deployment" ? "deployment" : "demonstration"} ${msg.index + 1}`);
}
function replayPoses() {
  const r = S.replay, f = (performance.now() - r.startedAt) / (1000 * r.dt);
  const i = Math.min(r.frames.length - 1, Math.floor(f)), j = Math.min(r.frames.length - 1, i + 1), a = Math.min(1, f - i);
  r.frame = i;
  S.view = r.view;
  if (i === r.frames.length - 1 && f > r.frames.length + 10) { S.replay = null; showCard("Replay finished", "Choose another episode on the right."); }
  return r.frames[i].map((p, k) => [0, 1, 2].map((c) => p[c] + (r.frames[j][k][c] - p[c]) * a));
}

// ---------------------------------------------------------------------------------------------- input -----
const keys = new Set();
const GAME_KEYS = new Set(["ArrowUp", "ArrowDown", "ArrowLeft", "ArrowRight", "Space", "Tab", "Backspace"]);
window.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT") return;
  if (GAME_KEYS.has(e.code)) e.preventDefault();
  if (!e.repeat) {
    if (e.code === "Space" || e.code === "Enter") { if (helpOpen()) toggleHelp(false); else requestStart(); }
    else if (e.code === "Backspace") send({ type: "discard" });
    else if (e.code === "Escape") { if (!$("help").hidden) toggleHelp(false); else send({ type: "pause" }); }
    else if (e.code === "KeyH" || e.key === "?") toggleHelp();
    else if (e.code === "KeyL" && !isClusterKey("KeyL")) S.showLidar = !S.showLidar;
    else if (e.code === "Tab") selectRobot(e.shiftKey ? -1 : 1);
  }
  keys.add(e.code);
});
window.addEventListener("keyup", (e) => keys.delete(e.code));
window.addEventListener("blur", () => keys.clear());
document.addEventListener("visibilitychange", () => send({ type: "visibility", hidden: document.hidden }));

function isClusterKey(code) {
  return S.plan && S.plan.drives.length > 1 && S.controls && S.controls.keys.some((k) => k.includes(code));
}
function selectRobot(step) {
  if (!S.hello) return;
  S.selected = (S.selected + step + S.hello.n_agents) % S.hello.n_agents;
  send({ type: "select", robot: S.selected });
}

function deadzone([x, y]) {  // radial, with rescaling: no "cross" feel, full range kept
  const d = S.controls ? S.controls.deadzone : 0.1, m = Math.hypot(x, y);
  if (m < d) return [0, 0];
  const k = Math.min(1, (m - d) / (1 - d)) / m;
  return [x * k, y * k];
}
function fromKeys(cluster) {  // [up, left, down, right] held -> a unit stick, up = +y
  let x = 0, y = 0;
  if (keys.has(cluster[0])) y += 1;
  if (keys.has(cluster[2])) y -= 1;
  if (keys.has(cluster[1])) x -= 1;
  if (keys.has(cluster[3])) x += 1;
  const m = Math.hypot(x, y);
  return m > 0 ? [x / m, y / m] : [0, 0];
}

const touch = { active: false, v: [0, 0] };
let lastButtons = {};
function pads() { return Array.from(navigator.getGamepads ? navigator.getGamepads() : []).filter(Boolean); }
function pressed(pad, b) { return pad && pad.buttons[b] && (pad.buttons[b].pressed || pad.buttons[b].value > 0.5); }

// a study's joint condition is taught with gamepads only (its plan says so, and its consent text): a person at
// the keyboard would leave robots idle. The gamepads the mapping's sticks need, or 0.
function gamepadsNeeded() {
  const plan = S.plan;
  if (!S.hello || !S.hello.joint_gamepads || !plan || plan.kind === "watch" || plan.drives.length < 2) return 0;
  return 1 + Math.max(...plan.drives.map((i) => (S.controls.sticks[i] || [0])[0]));
}
function missingGamepads() {
  const need = gamepadsNeeded(), have = pads().length;
  return need > have ? `This part is taught with ${need} gamepads (one stick per robot), not the keyboard: ` +
    `${have ? `${have} is connected` : "none is connected"}. Connect them and press a button on each.` : "";
}
function requestStart() {
  const missing = missingGamepads();
  if (missing) { toast(missing, 4000); if (S.card) onCard(S.card); return; }
  send({ type: "start" });
}

function readButtons(list) {
  list.forEach((pad, p) => {
    const edge = (b) => { const now = pressed(pad, b), key = `${p}:${b}`, was = lastButtons[key]; lastButtons[key] = now; return now && !was; };
    if (edge(0) && !helpOpen()) requestStart();  // A (with the help open: nothing behind it)
    if (edge(1)) send({ type: "discard" });     // B
    if (edge(9)) send({ type: "pause" });       // Start / Menu
    if (edge(15)) selectRobot(1);               // d-pad right
    if (edge(14)) selectRobot(-1);              // d-pad left
  });
}

function toAction([x, y], agent, turn) {
  // holonomic tasks: the stick is the force in screen directions (up is +y); differential-drive robots:
  // stick up is forward velocity, stick left is turning left (positive angular velocity). An agent with a third
  // action (a holonomic robot that also rotates) takes ``turn`` for it. The server scales these unit values to
  // the robot's limits.
  if (!S.hello) return [x, y];
  const action = layoutOf(agent) === "forward-turn" ? [y, -x] : [x, y];
  if (sizeOf(agent) > 2) action.push(turn || 0);
  while (action.length < (S.hello.action_dim || 2)) action.push(0);
  return action;
}
function turnKeys() { return (keys.has("KeyQ") ? 1 : 0) - (keys.has("KeyE") ? 1 : 0); }  // Q: counter-clockwise
function currentActions(list) {
  // gamepad y points down, the world's y up
  const pad0 = list[0];
  const stick = (pad, xa, ya) => pad ? deadzone([pad.axes[xa] || 0, -(pad.axes[ya] || 0)]) : [0, 0];
  const any = (...vs) => vs.find((v) => v[0] !== 0 || v[1] !== 0) || [0, 0];
  const plan = S.plan;
  if (!plan) return [];
  if (plan.kind === "watch" || plan.drives.length === 1) {
    const clusters = S.controls ? S.controls.keys : [];
    const agent = plan.kind === "watch" ? S.selected : plan.drives[0];
    const turn = turnKeys() || (pad0 ? -stick(pad0, 2, 3)[0] : 0);
    return [toAction(any(stick(pad0, 0, 1), touch.v, ...clusters.map(fromKeys)), agent, turn)];
  }
  return plan.drives.map((i, n) => {
    const [p, xa, ya] = S.controls.sticks[i] || [0, 0, 1];
    return toAction(any(stick(list[p], xa, ya), fromKeys(S.controls.keys[i] || []), n === 0 ? touch.v : [0, 0]), i,
                    turnKeys());
  });
}

let lastSend = 0;
function setHTML(id, html) {
  const el = $(id);
  if (el.innerHTML !== html) el.innerHTML = html;
}
function setText(id, text) {  // touch the DOM only when the text changes: no layout work on every frame
  const el = $(id);
  if (el.textContent !== text) el.textContent = text;
}
function inputFrame(now) {
  const list = pads();
  const joint = S.plan && S.plan.kind !== "watch" && S.plan.drives.length > 1 && S.controls;
  const keyboard = joint ? "The keyboard works too: " + S.plan.drives.map((i) => `robot ${i + 1} ${keyNames(S.controls.keys[i] || [])}`).join(", ") + "." :
    touchUI() ? "Or the on-screen stick under the arena." : "The keyboard works too: WASD or the arrow keys.";
  setText("pad-status", list.length ?
    `Gamepad${list.length > 1 ? "s" : ""}: ${list.map((p) => p.id).join(", ")}${list[0].mapping === "standard" ? "" : " (not in the standard mapping: buttons may differ)"}` :
    `No gamepad yet: press any button on it to connect (browsers show a gamepad to a page only after its first button press). ${keyboard}`);
  readButtons(list);
  const actions = currentActions(list);
  S.hold = keys.has("ShiftLeft") || keys.has("ShiftRight") || (list[0] && pressed(list[0], 5)) || touch.active;
  const who = S.plan && S.plan.kind !== "watch" ? S.plan.drives : [S.selected];
  setText("input-readout", actions.map((a, n) => `robot ${(who[n] ?? n) + 1}: [${a.slice(0, sizeOf(who[n] ?? n)).map((v) => v.toFixed(2)).join(", ")}]`).join("\n") +
    (S.hold ? " hold" : ""));
  // send at about 30 Hz while the page is visible: this is also the deadman's heartbeat
  if (now - lastSend >= 30 && !document.hidden && S.driving) {
    lastSend = now; seq++;
    sentAt.set(seq, now); stats.sent++;
    if (sentAt.size > 5000) sentAt.delete(sentAt.keys().next().value);
    const msg = { type: "input", seq, tick: S.tick, sent: now, actions, hold: !!S.hold, robot: S.selected };
    if (S.rtt != null) msg.rtt = S.rtt;
    if (S.attempt != null) msg.attempt = S.attempt;
    send(msg);
  }
}

function frame(now) {
  stats.frames.push(now);
  if (stats.frames.length > 2000) { stats.frames.splice(0, 1000); stats.frameWork.splice(0, 1000); }
  inputFrame(now);
  draw();
  stats.frameWork.push(performance.now() - now);
  requestAnimationFrame(frame);
}

// touch stick, for a phone or tablet on the LAN (r2bc teach --host 0.0.0.0)
function setupTouch() {
  if (!matchMedia("(pointer: coarse)").matches) return;  // phones and tablets; a mouse needs no stick
  $("touch").hidden = false;
  const base = $("stick"), knob = $("knob");
  const move = (e) => {
    const r = base.getBoundingClientRect(), cx = r.left + r.width / 2, cy = r.top + r.height / 2;
    let x = (e.clientX - cx) / (r.width / 2), y = -(e.clientY - cy) / (r.height / 2);
    const m = Math.hypot(x, y); if (m > 1) { x /= m; y /= m; }
    touch.v = deadzone([x, y]); touch.active = true;
    knob.style.left = `${(x + 1) * r.width / 2 - knob.offsetWidth / 2}px`; knob.style.top = `${(1 - y) * r.height / 2 - knob.offsetHeight / 2}px`;
  };
  const end = () => { touch.v = [0, 0]; touch.active = false; knob.style.left = ""; knob.style.top = ""; };
  base.addEventListener("pointerdown", (e) => { base.setPointerCapture(e.pointerId); move(e); });
  base.addEventListener("pointermove", (e) => { if (e.buttons) move(e); });
  base.addEventListener("pointerup", end); base.addEventListener("pointercancel", end);
  $("touch-a").onclick = () => requestStart();
  $("touch-b").onclick = () => send({ type: "discard" });
  $("touch-pause").onclick = () => send({ type: "pause" });
}

// ---------------------------------------------------------------------------------------------- help ------
const helpOpen = () => !$("help").hidden;
function toggleHelp(show) {
  const el = $("help"); el.hidden = show === undefined ? !el.hidden : !show;
  // the help covers the arena: an episode under way pauses rather than run on unseen
  if (!el.hidden && S.card && ["running", "countdown"].includes(S.card.phase)) send({ type: "pause" });
}
function buildHelp() {
  if (!S.controls || !S.hello) return;
  const c = S.controls;
  const rows = [
    ["Drive", "left stick · WASD · arrow keys · the touch stick (phones)"],
    ["Start / next", c.start], ["Redo this episode", c.discard], ["Pause", c.pause],
    ["Take over a robot (watch)", c.intervene_hold], ["Choose the robot (watch)", c.select_robot],
    ["LiDAR rays", c.lidar], ["This help", c.help],
  ];
  $("help-table").innerHTML = rows.map(([a, b]) => `<tr><td>${a}</td><td>${b}</td></tr>`).join("");
  const dz = $("deadzone"); dz.value = c.deadzone; $("deadzone-value").textContent = Number(c.deadzone).toFixed(2);
  dz.oninput = () => { $("deadzone-value").textContent = Number(dz.value).toFixed(2); };
  const n = S.hello.n_agents;
  $("joint-mapping").innerHTML = "<p>Joint mode: which stick and keys drive each robot</p>" +
    Array.from({ length: n }, (_, i) => {
      const st = c.sticks[i] || [0, 0, 1];
      const options = [[0, 0, 1], [0, 2, 3], [1, 0, 1], [1, 2, 3]].map((o) =>
        `<option value="${o}" ${String(o) === String(st) ? "selected" : ""}>pad ${o[0] + 1} ${o[1] ? "right" : "left"} stick</option>`).join("");
      return `<div>${agentLabel(i)}: <select data-agent="${i}">${options}</select> keys ${(c.keys[i] || []).map((k) => k.replace("Key", "").replace("Arrow", "")).join(" ")}</div>`;
    }).join("");
}
$("help-button").onclick = () => toggleHelp();
$("close-help").onclick = () => toggleHelp(false);
$("save-mapping").onclick = () => {
  const sticks = [...S.controls.sticks];
  document.querySelectorAll("#joint-mapping select").forEach((s) => { sticks[Number(s.dataset.agent)] = s.value.split(",").map(Number); });
  send({ type: "mapping", mapping: { deadzone: Number($("deadzone").value), sticks } });
  toast("Mapping saved with the session");
};
document.querySelectorAll("#views button").forEach((b) => b.onclick = () => {
  if (b.dataset.view === "replay") { S.replay = null; }
  send({ type: "view", view: b.dataset.view });
});

setupTouch();
connect();
requestAnimationFrame(frame);
