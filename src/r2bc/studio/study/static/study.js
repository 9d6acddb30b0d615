// r2bc study: the participant's walk and the experimenter's overview. Everything shown is asked of the server,
// which reads it from the study folder: a reload, a second tab or a restarted server shows the same step.
"use strict";

const $ = (sel) => document.querySelector(sel);

function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "text") node.textContent = v;
    else if (k.startsWith("on")) node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v);
  }
  for (const c of children) node.append(c);
  return node;
}

async function call(url, body) {
  const init = body === undefined ? {} : {method: "POST", headers: {"Content-Type": "application/json"},
                                         body: JSON.stringify(body)};
  const response = await fetch(url, {...init, cache: "no-store"});
  const data = await response.json().catch(() => ({}));
  if (!response.ok) throw Object.assign(new Error(data.error || `the server answered ${response.status}`),
                                        {status: response.status});
  return data;
}

function clock(seconds) {
  const s = Math.max(0, Math.ceil(seconds));
  return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`;
}

// ---- the participant's page ------------------------------------------------------------------------------
function participantPage() {
  const base = location.pathname.replace(/\/$/, "");
  let shown = null;          // the step on the page: re-rendered only when the server's step differs
  let studioSrc = null;
  const main = $("#step");

  const stepKey = (s) => JSON.stringify([s.step, s.teaching && s.teaching.port]);

  async function poll() {
    try {
      const state = await call(`${base}/api/step`);
      $("#offline").classList.add("hidden");
      if (stepKey(state) !== shown) { shown = stepKey(state); render(state); }
      if (state.teaching) updateTimer(state.teaching);
    } catch (err) {
      if (err.status === 403) { main.replaceChildren(el("p", {text: "This link is not valid here."})); return; }
      $("#offline").classList.remove("hidden");
    }
    setTimeout(poll, 1000);
  }

  function header(state) {
    const s = state.step;
    $("#title").textContent = state.title;
    const where = {consent: "Welcome", practice: "Practice", teach: `Part ${s.position} of ${state.conditions}`,
                   tlx: `Part ${s.position} of ${state.conditions}: questions`, break: "Break",
                   sus: "Questions about the tool", comment: "Your comments", thanks: "Thank you",
                   withdrawn: "Stopped"}[s.kind];
    $("#where").textContent = `${state.participant} · ${where}`;
    $("#stop").classList.toggle("hidden", s.kind === "thanks" || s.kind === "withdrawn");
  }

  function submit(kind, value, error) {
    call(`${base}/api/answer`, {kind, value}).then((state) => { shown = stepKey(state); render(state); })
      .catch((err) => { error.textContent = err.message; });
  }

  function render(state) {
    header(state);
    const s = state.step;
    const teaching = s.kind === "practice" || s.kind === "teach";
    const studio = teaching && state.teaching.port !== null;  // null: the studio is starting
    $("#teach").classList.toggle("hidden", !studio);
    main.classList.toggle("hidden", studio);
    $("#timer").classList.toggle("hidden", !studio);  // the condition's clock shows once its studio is ready
    if (!studio && studioSrc !== null) { $("#studio").removeAttribute("src"); studioSrc = null; }
    const error = el("p", {class: "error", role: "alert"});
    if (s.kind === "consent") {
      main.replaceChildren(el("h1", {text: "Before you begin"}), el("p", {class: "lead", text: state.consent}),
        el("div", {class: "row"}, el("button", {id: "agree", type: "button", text: "I agree: begin",
                                                onclick: () => submit("consent", true, error)}),
           el("button", {class: "quiet", type: "button", text: "I do not wish to take part",
                         onclick: () => $("#confirm").classList.remove("hidden")})), error);
    } else if (teaching) {
      if (state.teaching.port === null) {
        main.replaceChildren(el("h1", {text: "Starting the studio…"}));
        return;
      }
      const src = `${location.protocol}//${location.hostname}:${state.teaching.port}/?token=${state.teaching.token}`;
      if (src !== studioSrc) { studioSrc = src; $("#studio").src = src; }
      $("#studio").focus();
    } else if (s.kind === "tlx") {
      main.replaceChildren(tlxForm(state, error));
    } else if (s.kind === "break") {
      const started = performance.now(), total = state.break_seconds;
      const left = el("div", {class: "big", id: "break-left", text: clock(total)});
      const go = el("button", {id: "continue", type: "button", text: "Continue", disabled: ""});
      go.onclick = () => submit("break", Math.round((performance.now() - started) / 100) / 10, error);
      const tick = () => {
        if (!document.body.contains(left)) return;
        const remaining = total - (performance.now() - started) / 1000;
        left.textContent = clock(remaining);
        if (remaining <= 0) go.removeAttribute("disabled"); else setTimeout(tick, 250);
      };
      main.replaceChildren(el("h1", {text: "Take a break"}),
        el("p", {class: "lead", text: "Rest your hands and eyes. The next part begins when you press Continue."}),
        left, el("div", {class: "row"}, go), error);
      tick();
    } else if (s.kind === "sus") {
      main.replaceChildren(susForm(state, error));
    } else if (s.kind === "comment") {
      const text = el("textarea", {id: "comment", rows: "5", maxlength: "2000"});
      main.replaceChildren(el("h1", {text: "Anything you want to tell us?"}),
        el("p", {class: "lead", text: "Optional: what was easy, what was hard, what you would change."}), text,
        el("div", {class: "row"}, el("button", {id: "finish", type: "button", text: "Finish",
                                                onclick: () => submit("comment", text.value, error)})), error);
    } else if (s.kind === "thanks") {
      main.replaceChildren(el("h1", {text: "Thank you!"}),
        el("p", {class: "lead", text: "You have finished. Everything is saved; you may close this page."}));
    } else if (s.kind === "withdrawn") {
      main.replaceChildren(el("h1", {text: "You have stopped taking part"}),
        el("p", {class: "lead", text: "Thank you for your time. What you did until now is kept, marked as " +
                                      "withdrawn. You may close this page."}));
    }
  }

  function tlxForm(state, error) {
    const form = el("form", {id: "tlx"});
    form.append(el("h1", {text: "How was that part?"}),
      el("p", {class: "lead", text: "For each question, click the box that matches how you felt during the part " +
                                    "you just finished (NASA-TLX)."}));
    for (const item of state.items) {
      const scale = el("div", {class: "scale"});
      for (let v = 0; v <= 100; v += 5) {
        scale.append(el("label", {title: String(v)},
          el("input", {type: "radio", name: item.key, value: String(v), "aria-label": `${item.name} ${v}`})));
      }
      form.append(el("fieldset", {}, el("legend", {text: item.name}),
        el("p", {class: "question", text: item.question}), scale,
        el("div", {class: "anchors"}, el("span", {text: item.low}), el("span", {text: item.high}))));
    }
    form.append(el("div", {class: "row"}, el("button", {id: "send", type: "submit", text: "Send"})), error);
    form.onsubmit = (event) => {
      event.preventDefault();
      const value = {}, missing = [];
      for (const item of state.items) {
        const checked = form.querySelector(`input[name="${item.key}"]:checked`);
        if (checked) value[item.key] = Number(checked.value); else missing.push(item.name);
      }
      if (missing.length) { error.textContent = `Please answer: ${missing.join(", ")}`; return; }
      submit("tlx", value, error);
    };
    return form;
  }

  function susForm(state, error) {
    const form = el("form", {id: "sus"});
    const words = ["Strongly disagree", "Disagree", "Neutral", "Agree", "Strongly agree"];
    form.append(el("h1", {text: "About the tool"}),
      el("p", {class: "lead", text: "Thinking of the whole session, how much do you agree with each statement?"}));
    state.items.forEach((statement, i) => {
      const row = el("div", {class: "likert"});
      words.forEach((word, j) => row.append(el("label", {},
        el("input", {type: "radio", name: `sus${i + 1}`, value: String(j + 1), "aria-label": `${i + 1}: ${word}`}),
        el("span", {text: word}))));
      form.append(el("fieldset", {}, el("legend", {text: `${i + 1}. ${statement}`}), row));
    });
    form.append(el("div", {class: "row"}, el("button", {id: "send", type: "submit", text: "Send"})), error);
    form.onsubmit = (event) => {
      event.preventDefault();
      const value = [], missing = [];
      state.items.forEach((_, i) => {
        const checked = form.querySelector(`input[name="sus${i + 1}"]:checked`);
        if (checked) value.push(Number(checked.value)); else missing.push(i + 1);
      });
      if (missing.length) { error.textContent = `Please answer statement ${missing.join(", ")}`; return; }
      submit("sus", value, error);
    };
    return form;
  }

  function updateTimer(t) {
    const box = $("#timer");
    if (t.finishing) { box.textContent = "Time is up: saving…"; return; }
    box.textContent = `${clock(t.seconds_left)} of teaching left`;
    box.classList.toggle("low", t.seconds_left < 30);
  }

  $("#stop").onclick = () => $("#confirm").classList.remove("hidden");
  $("#cancel").onclick = () => $("#confirm").classList.add("hidden");
  $("#withdraw").onclick = () => {
    call(`${base}/api/withdraw`, {reason: $("#reason").value}).then((state) => {
      $("#confirm").classList.add("hidden"); shown = stepKey(state); render(state);
    }).catch((err) => { $("#offline").classList.remove("hidden"); });
  };
  poll();
}

// ---- the experimenter's page -----------------------------------------------------------------------------
function experimenterPage() {
  const body = $("#participants tbody");
  async function refresh() {
    try {
      const state = await call("/api/study");
      $("#offline").classList.add("hidden");
      $("#title").textContent = state.title;
      $("#where").textContent = `experimenter · ${state.folder}`;
      $("#plan").textContent = `Task ${state.task}; conditions ${state.conditions.join(", ")}; ` +
        `${state.minutes} person-minutes each. ${state.participants.length} participants.`;
      body.replaceChildren(...state.participants.map(row));
    } catch (err) {
      $("#offline").classList.remove("hidden");
    }
    setTimeout(refresh, 2000);
  }

  function row(p) {
    const step = p.step;
    const now = step.kind + (step.condition && step.kind !== "practice" ? ` (${step.condition})` : "");
    const link = p.link ? `${location.origin}${p.link}` : "";
    const withdraw = el("button", {class: "quiet", type: "button", text: "Withdraw"});
    withdraw.onclick = () => {
      const reason = prompt(`Withdraw ${p.id}? Everything recorded is kept. A reason (optional):`);
      if (reason !== null) call(`/api/participants/${p.id}/withdraw`, {reason}).then(refresh);
    };
    return el("tr", {id: `row-${p.id}`},
      el("td", {text: p.id + (p.simulated ? " (simulated)" : "")}),
      el("td", {class: `status-${p.status}`, text: p.status}),
      el("td", {class: p.late_ticks.length ? "late" : "", text: p.late_ticks.length ? p.late_ticks.map((l) =>
        `${l.condition}: a tick ${(l.tick_late_max_ms / 1000).toFixed(1)} s late`).join("; ") : "on time"}),
      el("td", {text: p.order.join(" → ")}),
      el("td", {text: p.teaching ? `${now}: teaching` : now}),
      el("td", {text: `${p.done} of ${p.of} steps`}),
      el("td", {text: p.next_condition || "—"}),
      el("td", {}, link ? el("code", {class: "link", text: link}) : ""),
      el("td", {}, p.status === "enrolled" ? withdraw : ""));
  }

  $("#enrol").onclick = () => call("/api/participants", {}).then((p) => {
    $("#enrolled").textContent = `${p.id} enrolled: open ${location.origin}${p.link} on their screen`;
  }).catch((err) => { $("#enrolled").textContent = err.message; });
  refresh();
}
