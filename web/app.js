// bedside web app: the patient view (/) and the caregiver view (/care), one script.
// Everything goes through the robot's HTTP API; every state-changing request carries the
// X-Bedside-Client header the API's cross-origin gate asks of a page, and off loopback the
// session cookie set by POST /login (HttpOnly: this script never sees the token).
"use strict";

(function () {
  const $ = (id) => document.getElementById(id);
  const view = location.pathname === "/care" ? "care" : "patient";
  // The stream sends a status at least every 0.5 s; none for this long means it is dead.
  const STALE_MS = 1500;
  const RECONNECT_MS = 1000;
  const TRAIL_POINTS = 600;

  let config = null, map = null, text = {};
  let status = null, live = false, lastEvent = 0, source = null;
  let missions = [];
  const trail = [];
  let fixMark = null, lastPositionSince = null;
  let drive = null; // the active drive step: { key, path, total }

  // Words of the patient view: the configured text with {placeholders} filled in.
  function t(key, vars) {
    let s = text[key] || key;
    for (const [k, v] of Object.entries(vars || {})) s = s.split(`{${k}}`).join(v);
    return s;
  }

  // Which view asks (the robot records who pressed a stop).
  const CLIENT = `web-${view}`;
  // This page's own id for the joystick's lease: a second page is told another device drives.
  // (getRandomValues, not randomUUID: the robot is served over plain HTTP, not a secure context.)
  const PAGE_ID = Array.from(crypto.getRandomValues(new Uint8Array(8)), (b) => b.toString(16).padStart(2, "0")).join("");

  async function api(method, path, body) {
    const headers = { "X-Bedside-Client": CLIENT };
    const init = { method, headers, credentials: "same-origin" };
    if (body !== undefined) {
      headers["Content-Type"] = "application/json";
      init.body = JSON.stringify(body);
    }
    let response;
    try {
      response = await fetch(path, init);
    } catch (e) {
      return { ok: false, status: 0, data: { error: "no connection to the robot" } };
    }
    let data = null;
    try { data = await response.json(); } catch (e) { data = null; }
    return { ok: response.ok, status: response.status, data };
  }
  const errorOf = (r) => (r.data && r.data.error) || `failed (${r.status})`;

  function show(which) {
    for (const id of ["login", "patient", "care"]) $(id).hidden = id !== which;
  }

  // ---- Start, and signing in off loopback ----
  async function start() {
    const r = await api("GET", "/web/config");
    if (r.status === 401) {
      show("login");
      $("token").focus();
      return;
    }
    if (!r.ok) {
      setConnection(false);
      setTimeout(start, RECONNECT_MS);
      return;
    }
    config = r.data;
    text = config.text;
    setupCommon();
    if (view === "care") setupCare(); else setupPatient();
    show(view);
    connect();
    refreshMissions();
  }

  $("login-form").addEventListener("submit", async (e) => {
    e.preventDefault();
    const r = await api("POST", "/login", { token: $("token").value });
    if (r.ok) { $("token").value = ""; $("login-error").textContent = ""; start(); }
    else $("login-error").textContent = errorOf(r);
  });

  function setupCommon() {
    document.documentElement.lang = document.documentElement.lang || "en";
    $("title").textContent = view === "care" ? `${t("title")} — caregiver` : t("title");
    document.title = $("title").textContent;
    $("stop").textContent = t("stop");
    $("switch-view").textContent = view === "care" ? "Patient view" : "Caregiver view";
    $("switch-view").href = view === "care" ? "/" : "/care";
  }

  // STOP works from the first moment the page is there — on the sign-in screen too: an e-stop is
  // something anyone in the room may press (the API takes it without the token).
  $("stop").addEventListener("click", async () => {
    const r = await api("POST", "/estop", { reason: view === "care" ? "STOP on the caregiver's screen" : "STOP on the patient's screen" });
    // Before the page has its words (the sign-in screen), in English.
    if (r.ok) {
      if (!config) alertBanner("Stopped");
    } else if (config) {
      alertBanner(t("stop_failed", { error: errorOf(r) }));
    } else {
      alertBanner(`STOP did not reach the robot (${errorOf(r)}). Press it again, or hold the robot back by hand.`);
    }
  });

  function alertBanner(message) {
    const b = $("banner");
    b.textContent = message; b.className = "banner stopped"; b.hidden = false;
  }

  // ---- The status stream, and telling a live one from a dead one ----
  function connect() {
    if (source) source.close();
    source = new EventSource("/status/stream");
    source.addEventListener("status", (e) => {
      lastEvent = Date.now();
      status = JSON.parse(e.data);
      setConnection(true);
      onStatus();
    });
    source.addEventListener("mission", () => { lastEvent = Date.now(); refreshMissions(); });
    source.onerror = () => {
      setConnection(false);
      source.close();
      source = null;
      setTimeout(connect, RECONNECT_MS);
    };
  }

  // A page leaving (or kept in the back-forward cache, or frozen in a background tab) gives
  // its stream back: a frozen page would hold one of api.max_status_streams and one of the
  // browser's six connections to the robot while showing nothing.
  const release = () => { if (source) { source.close(); source = null; } live = false; };
  window.addEventListener("pagehide", release);
  document.addEventListener("freeze", release);
  window.addEventListener("pageshow", (e) => { if (e.persisted && config) connect(); });
  document.addEventListener("resume", () => { if (config) connect(); });

  setInterval(() => {
    if (live && Date.now() - lastEvent > STALE_MS) {
      setConnection(false);
      connect();
    }
  }, 250);

  function setConnection(up) {
    if (live === up) return;
    live = up;
    $("conn").dataset.state = up ? "live" : "down";
    $("conn-text").textContent = up ? t("connected") : t("disconnected");
    if (!up) {
      stopPad();
      render();
    } else {
      refreshMissions();
    }
  }

  let refreshing = false, again = false;
  async function refreshMissions() {
    if (refreshing) { again = true; return; }
    refreshing = true;
    const r = await api("GET", "/missions");
    refreshing = false;
    if (r.ok) { missions = r.data; render(); }
    if (again) { again = false; refreshMissions(); }
  }

  // ---- What the robot is doing ----
  function activeStep() {
    const a = status && status.active;
    if (!a || !a.state || a.state.state !== "active") return null;
    return { record: a, step: a.state.step, mission: a.mission };
  }

  // The place the active drive goes to, if a drive is what it is doing.
  function driveTarget(active) {
    if (!active) return null;
    const m = active.mission;
    if (m.kind === "fetch" && active.step === 0) return m.from;
    if (m.kind === "fetch" && active.step === 2) return m.to || config.patient_place;
    if (m.kind === "home" && active.step === 0) return "home";
    if (m.kind === "go-to" && active.step === 0 && m.place) return m.place;
    return null;
  }

  function describe(active) {
    const m = active.mission, s = active.step;
    if (m.kind === "fetch") {
      const item = m.item;
      return [t("to_source", { place: m.from, item }), t("loading", { item }), t("coming", { item }), t("here", { item })][s] || "";
    }
    if (m.kind === "home") return s === 0 ? t("going_home") : t("fixing");
    return t("going_to", { place: m.place || "place" });
  }

  const condition = (name) => status ? status.conditions.find((c) => c.condition === name) : null;

  // The stop that holds the robot, most pressing first: an e-stop, a protective stop (a bumper
  // contact, or another), a pause, or the missions waiting for someone to say "go on".
  function stopNow() {
    if (!status || !status.stops) return null;
    const s = status.stops;
    if (s.estop) return { kind: "estop", reason: s.estop.reason, by: s.estop.by };
    if (s.protective) {
      const bumper = status.fault && status.fault.fault === "bumper";
      return { kind: bumper ? "bumper" : "protective", reason: s.protective.reason };
    }
    if (s.pause) return { kind: "pause", reason: s.pause.reason };
    if (s.waiting && !condition("manual") && !condition("lost")) return { kind: "waiting", reason: s.waiting };
    return null;
  }
  const latched = () => { const s = stopNow(); return s && (s.kind === "estop" || s.kind === "bumper" || s.kind === "protective") ? s : null; };

  function onStatus() {
    const p = status.pose;
    const last = trail[trail.length - 1];
    if (!last || Math.hypot(last.x - p.x_mm, last.y - p.y_mm) > 5) {
      trail.push({ x: p.x_mm, y: p.y_mm });
      if (trail.length > TRAIL_POINTS) trail.shift();
    }
    const pos = status.position;
    if (pos.state === "fixed" && pos.since_ms !== lastPositionSince) {
      fixMark = { x: p.x_mm, y: p.y_mm };
    }
    lastPositionSince = pos.since_ms;
    const active = activeStep();
    const target = driveTarget(active);
    const key = target ? `${active.record.id}/${active.step}` : null;
    if (!key) drive = null;
    else if (!drive || drive.key !== key) {
      const path = BedsideMap.routePath(config, { x: p.x_mm, y: p.y_mm }, target);
      drive = { key, path, total: BedsideMap.pathLength(path) };
    }
    render();
  }

  function progress() {
    if (!drive || !status || drive.total <= 0) return null;
    const done = BedsideMap.alongPath(drive.path, { x: status.pose.x_mm, y: status.pose.y_mm });
    const left = Math.max(0, drive.total - done);
    // At cruise speed, with a second for each turn left and the ramps: an estimate, said as one.
    const turns = Math.max(0, drive.path.length - 1);
    const seconds = Math.max(1, Math.round(left / config.max_speed_mm_s + turns * 1.0 + 1));
    return { fraction: Math.min(1, done / drive.total), seconds };
  }

  function render() {
    if (!config) return;
    renderBanner();
    if (view === "care") renderCare(); else renderPatient();
  }

  function renderBanner() {
    const b = $("banner");
    const f = latched();
    const lost = condition("lost");
    if (!live) {
      b.className = "banner down"; b.textContent = t("disconnected"); b.hidden = false;
    } else if (f && view === "care") {
      // The patient view says it in its own panel, with the Continue button.
      b.className = "banner stopped";
      b.textContent = f.kind === "bumper"
        ? `Stopped: ${f.reason}. To free it, hold the pad and drag away from the contact (it backs off slowly, only away from it); then Reset, and Resume.`
        : f.kind === "estop"
          ? `Emergency stop (${f.reason}, by ${f.by}). Reset it when it is safe, then Resume.`
          : `Protective stop: ${f.reason}. Reset it once its cause is gone, then Resume.`;
      b.hidden = false;
    } else if ((lost || status.control.mode === "lost") && view === "care") {
      const reason = lost ? lost.reason : status.control.reason;
      b.className = "banner lost";
      b.textContent = `Lost: ${reason}. Drive the robot to its home corner with the joystick, then press "At home now".`;
      b.hidden = false;
    } else {
      b.hidden = true;
    }
  }

  // A latched stop in words (the runtime words it: for the caregiver view).
  function faultText() {
    const f = latched();
    if (!f) return "nothing latched";
    return f.kind === "estop" ? `emergency stop (${f.reason}, by ${f.by})` : f.reason;
  }

  // ---- Patient view ----
  function setupPatient() {
    $("ask-h").textContent = t("ask_title");
    $("queue-h").textContent = t("queue_title");
    $("urgent-text").textContent = t("urgent");
    $("continue").textContent = t("continue");
    const box = $("items");
    box.textContent = "";
    const ask = async (button, mission, what) => {
      button.disabled = true;
      const priority = $("urgent").checked ? "urgent" : "normal";
      const r = await api("POST", "/missions", { mission, priority });
      $("ask-result").textContent = r.ok ? t("asked", { what }) : errorOf(r);
      $("urgent").checked = false;
      setTimeout(() => { button.disabled = false; }, 1000);
      refreshMissions();
    };
    for (const item of config.items) {
      const b = document.createElement("button");
      b.type = "button";
      b.dataset.item = item.name;
      const words = item.label || t("bring", { item: item.name });
      if (item.icon) {
        const icon = document.createElement("span");
        icon.className = "icon"; icon.setAttribute("aria-hidden", "true"); icon.textContent = item.icon;
        b.append(icon);
      }
      b.append(document.createTextNode(words));
      b.addEventListener("click", () => ask(b, { kind: "fetch", item: item.name, from: item.from, to: item.to }, words));
      box.append(b);
    }
    const home = document.createElement("button");
    home.type = "button"; home.id = "go-home"; home.className = "secondary";
    home.textContent = t("go_home");
    home.addEventListener("click", () => ask(home, { kind: "home" }, t("go_home")));
    box.append(home);
    // Continue: the patient's "go on" — a reset of a stop the robot can be freed from, then a
    // resume. What the robot answers is for the caregiver view; the patient reads plain words.
    $("continue").addEventListener("click", async () => {
      const before = stopNow();
      $("continue-error").textContent = "";
      if (before && before.kind !== "pause" && before.kind !== "waiting") {
        const r = await api("POST", "/faults/reset");
        if (!r.ok) { $("continue-error").textContent = before.kind === "bumper" ? t("bumped_help") : t("needs_help"); return; }
      }
      const r = await api("POST", "/queue/resume");
      if (!r.ok) $("continue-error").textContent = t("needs_help");
    });
  }

  function missionWords(m) {
    if (m.kind === "fetch") {
      const item = config.items.find((i) => i.name === m.item);
      return (item && item.label) || t("bring", { item: m.item });
    }
    if (m.kind === "home") return t("go_home");
    return t("going_to", { place: m.place || "place" });
  }

  // The patient's words for each stop, and what to do next.
  const STOP_WORDS = {
    estop: ["stopped", "stopped_help"],
    bumper: ["bumped", "bumped_help"],
    protective: ["halted", "needs_help"],
    pause: ["paused", "paused_help"],
    waiting: ["waiting", "waiting_help"],
  };

  function renderPatient() {
    const active = activeStep();
    const stop = live ? stopNow() : null;
    let words;
    if (!live) words = t("disconnected");
    else if (!status) words = "…";
    else if (stop) words = t(STOP_WORDS[stop.kind][0], { reason: stop.reason || "" });
    else if (condition("lost") || condition("manual")) words = t("needs_help");
    else if (active) words = describe(active);
    else words = t("idle");
    if ($("now").textContent !== words) $("now").textContent = words;
    $("stopped-box").hidden = !stop;
    $("stopped-box").dataset.stop = stop ? stop.kind : "";
    const help = stop ? t(STOP_WORDS[stop.kind][1]) : "";
    if ($("stopped-help").textContent !== help) $("stopped-help").textContent = help;
    const f = stop && stop.kind !== "pause" && stop.kind !== "waiting";
    // What `bedside listen` last heard (issue 20), where the page keeps a place for it.
    const v = live && status && status.voice;
    const heard = v ? t("heard", { text: `${v.heard} — ${v.done}` }) : "";
    if ($("heard").textContent !== heard) $("heard").textContent = heard;
    $("heard").hidden = !v;
    // Progress and time left along a drive.
    const pr = live && !f ? progress() : null;
    $("progress-box").hidden = !pr;
    if (pr) {
      $("progress").value = pr.fraction;
      $("eta").textContent = t("time_left", { seconds: pr.seconds });
    }
    // The wait steps' confirmations.
    const want = live && active && active.mission.kind === "fetch" && (active.step === 1 || active.step === 3)
      ? { what: active.step === 1 ? "load" : "unload", id: active.record.id } : null;
    const box = $("confirm");
    const key = want ? `${want.id}/${want.what}` : "";
    if (box.dataset.key !== key) {
      box.dataset.key = key;
      box.textContent = "";
      if (want) {
        const b = document.createElement("button");
        b.type = "button"; b.id = want.what === "load" ? "loaded" : "taken";
        b.textContent = want.what === "load" ? t("loaded_button") : t("taken_button");
        b.addEventListener("click", async () => {
          b.disabled = true;
          const r = await api("POST", `/missions/${want.id}/confirm`, { what: want.what });
          if (!r.ok) { b.disabled = false; $("ask-result").textContent = errorOf(r); }
        });
        box.append(b);
      }
    }
    renderQueue($("queue"), false);
  }

  function renderQueue(list, care) {
    const open = missions.filter((m) => m.state.state === "queued" || m.state.state === "active");
    const key = open.map((m) => `${m.id}:${m.state.state}:${m.priority}`).join(",");
    if (list.dataset.key === key) return;
    list.dataset.key = key;
    list.textContent = "";
    if (open.length === 0) {
      const li = document.createElement("li");
      li.textContent = care ? "Nothing queued" : t("queue_empty");
      list.append(li);
      return;
    }
    for (const m of open) {
      const li = document.createElement("li");
      const label = document.createElement("span");
      const urgent = m.priority === "urgent" ? ` (${t("urgent")})` : "";
      const state = m.state.state === "active" ? (care ? " — active" : " — now") : "";
      label.textContent = `${care ? `#${m.id} ` : ""}${missionWords(m.mission)}${urgent}${state}`;
      const cancel = document.createElement("button");
      cancel.type = "button"; cancel.className = "secondary";
      cancel.textContent = t("cancel");
      cancel.setAttribute("aria-label", `${t("cancel")}: ${missionWords(m.mission)}`);
      cancel.addEventListener("click", async () => {
        cancel.disabled = true;
        await api("POST", `/missions/${m.id}/cancel`);
        refreshMissions();
      });
      li.append(label, cancel);
      list.append(li);
    }
  }

  // ---- Caregiver view ----
  function setupCare() {
    map = new BedsideMap.RoomMap($("map"), config);
    window.addEventListener("resize", () => render());
    $("reset").addEventListener("click", async () => {
      const r = await api("POST", "/faults/reset");
      $("reset-result").textContent = r.ok ? "Fault reset." : `Reset refused: ${errorOf(r)}`;
    });
    $("at-home").addEventListener("click", async () => {
      $("manual-result").textContent = "Taking ranges at home…";
      const r = await api("POST", "/home/arrived");
      $("manual-result").textContent = r.ok ? "Position renewed at home." : `No fix: ${errorOf(r)}`;
    });
    $("give-back").addEventListener("click", async () => {
      const r = await api("POST", "/manual/release");
      $("manual-result").textContent = r.ok ? "Control is back with the missions." : `Refused: ${errorOf(r)}`;
    });
    $("confirm-pose").addEventListener("click", async () => {
      const r = await api("POST", "/pose/confirm");
      $("pose-result").textContent = r.ok ? "Pose confirmed." : `Refused: ${errorOf(r)}`;
    });
    $("pause").addEventListener("click", async () => {
      const reason = $("pause-reason").value.trim();
      const r = await api("POST", "/queue/pause", reason ? { reason } : undefined);
      $("queue-result").textContent = r.ok ? "Queue paused." : errorOf(r);
    });
    $("resume").addEventListener("click", async () => {
      const r = await api("POST", "/queue/resume");
      $("queue-result").textContent = r.ok ? "Queue resumed." : errorOf(r);
    });
    setupPad();
  }

  function faultMark(f) {
    if (!f) return null;
    return f.kind === "bumper" ? "BUMPER" : f.kind === "estop" ? "STOPPED" : "FAULT";
  }

  const fmt = (v, d) => (typeof v === "number" ? v.toFixed(d) : "–");

  function renderCare() {
    const f = latched();
    map.draw(status ? {
      pose: status.pose, live, trail, fix: fixMark,
      path: drive && live ? drive.path : null,
      fault: faultMark(f),
    } : null);
    if (!status) return;
    // What the map drew, for a screen reader's summary below and for the browser tests.
    const drawn = $("map").dataset;
    drawn.x = status.pose.x_mm.toFixed(1); drawn.y = status.pose.y_mm.toFixed(1); drawn.live = String(live);
    const p = status.pose;
    const summary = `${live ? "Robot at" : "Last known pose (not live):"} x ${fmt(p.x_mm, 0)} mm, y ${fmt(p.y_mm, 0)} mm, heading ${fmt(p.heading_deg, 0)}°; ${status.mode}.`;
    $("map-summary").textContent = summary;
    $("map").setAttribute("aria-label", `Map of the room. ${summary}`);
    const facts = [
      ["Mode", status.mode],
      ["Control", status.control.mode],
      ["Position", `${status.position.state} (by ${status.position.by})`],
      ["Pose", `${fmt(status.pose.x_mm, 0)}, ${fmt(status.pose.y_mm, 0)} mm, ${fmt(status.pose.heading_deg, 1)}°${live ? "" : " — not live"}`],
      ["Wheels", `${fmt(status.wheel_speed_mm_s.left, 0)} / ${fmt(status.wheel_speed_mm_s.right, 0)} mm/s`],
      ["Motion", status.motion.state + (status.motion.segment !== undefined ? ` ${status.motion.segment + 1}/${status.motion.of}` : "")],
      ["Active", status.active ? `#${status.active.id} ${status.active.state.description || ""}` : "none"],
      ["Conditions", status.conditions.length ? status.conditions.map((c) => c.reason ? `${c.condition}: ${c.reason}` : (c.fault ? `${c.condition}: ${c.fault}` : c.condition)).join("; ") : "all well"],
    ];
    const dl = $("facts");
    dl.textContent = "";
    for (const [k, v] of facts) {
      const dt = document.createElement("dt"), dd = document.createElement("dd");
      dt.textContent = k; dd.textContent = v;
      dl.append(dt, dd);
    }
    $("fault-text").textContent = f ? `Latched: ${faultText()}.` : "None latched.";
    $("reset").disabled = !f;
    $("pose-panel").hidden = status.position.state !== "unknown";
    $("pose-text").textContent = `The robot does not know where it is (${status.position.by}). It last knew x ${fmt(status.pose.x_mm, 0)} mm, y ${fmt(status.pose.y_mm, 0)} mm, heading ${fmt(status.pose.heading_deg, 0)}°. Confirm only if it stands there; otherwise drive it home and press "At home now". Nothing moves until you then press Resume.`;
    const q = status.queue;
    $("queue-state").textContent = q.queue === "paused" ? `Held: ${q.reason}` : `Running; ${status.queued} queued.`;
    renderPadState();
    renderQueue($("care-queue"), true);
    renderHistory();
  }

  function renderHistory() {
    const done = missions.filter((m) => m.state.state !== "queued" && m.state.state !== "active").slice(-20).reverse();
    const body = $("history");
    const key = done.map((m) => `${m.id}:${m.state.state}`).join(",");
    if (body.dataset.key === key) return;
    body.dataset.key = key;
    body.textContent = "";
    for (const m of done) {
      const tr = document.createElement("tr");
      const why = m.state.reason || m.state.during || "";
      const cells = [`#${m.id}`, missionWords(m.mission), why ? `${m.state.state}: ${why}` : m.state.state,
        m.finished_ms ? new Date(m.finished_ms).toLocaleTimeString() : "–"];
      for (const c of cells) { const td = document.createElement("td"); td.textContent = c; tr.append(td); }
      body.append(tr);
    }
  }

  // ---- The on-screen joystick: hold to drive, a lease renewed at 20 Hz ----
  // The lease is exclusive: another page holding it makes this one say so, and drive only after
  // "Take over"; a page whose lease was taken over stops and says who has it.
  let padTimer = null, deflection = { forward: 0, turn: 0 }, inFlight = null;
  let padWords = null, takeOver = false;
  const keys = new Set();

  // One drive request at a time: a slow link skips renewals rather than queueing them.
  function sendDrive() {
    if (inFlight || !live) return;
    const body = { ...deflection, client: PAGE_ID, take_over: takeOver };
    inFlight = api("POST", "/manual/drive", body).then((r) => {
      inFlight = null;
      if (r.ok) {
        takeOver = false;
        $("take-over").hidden = true;
        const recovering = r.data && r.data.mover && r.data.mover.mover === "recovery";
        padSays(recovering ? "Backing off the contact — slowly, only away from it; let go to stop" : "Driving — let go to stop");
        return;
      }
      const why = errorOf(r);
      if (padTimer === null) return;
      // Refused: stop pressing (the robot does not move for this page) and say why.
      endHold();
      if (why.includes("another device")) {
        padSays("Driving from another device: take over to drive from here");
        $("take-over").hidden = false;
      } else if (why.includes("took over")) {
        padSays("Another device took over the joystick");
      } else {
        padSays(`Not driving: ${why}`);
      }
    });
  }

  function padSays(words) { padWords = words; renderPadState(); }

  function renderPadState() {
    const state = $("pad-state");
    if (!state) return;
    const f = latched();
    let words = padWords;
    if (!words) {
      words = f && f.kind === "bumper" && status && status.stops.mover && status.stops.mover.mover !== "recovery"
        ? "Contact: hold and drag away from it to back the robot off slowly"
        : "Not driving";
    }
    if (state.textContent !== words) state.textContent = words;
  }

  function holdPad() {
    $("pad").dataset.held = "true";
    padSays("Driving — let go to stop");
    if (!padTimer) {
      sendDrive();
      padTimer = setInterval(sendDrive, 50);
    }
  }

  // The page stops pressing (without telling the robot: it was refused, or lost the lease).
  function endHold() {
    if (padTimer) clearInterval(padTimer);
    padTimer = null;
    keys.clear();
    setDeflection(0, 0);
    const pad = $("pad");
    if (pad) { pad.dataset.held = "false"; $("knob").style.transform = ""; }
  }

  function stopPad(keepalive) {
    const wasHeld = padTimer !== null;
    endHold();
    if (!$("pad")) return;
    if (wasHeld) {
      padSays(null);
      // The lease stops the robot anyway; this only stops it sooner. A drive request still on
      // its way would press the dead-man again (for one lease): stop again once it is in.
      const stop = () => fetch("/manual/drive/stop", { method: "POST", keepalive: !!keepalive, credentials: "same-origin", headers: { "X-Bedside-Client": CLIENT, "Content-Type": "application/json" }, body: JSON.stringify({ client: PAGE_ID }) }).catch(() => {});
      stop();
      if (inFlight) inFlight.then(stop);
    }
  }

  // What the page asks of the robot, on the pad for anyone inspecting the page to read (the tests do).
  function setDeflection(forward, turn) {
    deflection = { forward, turn };
    const pad = $("pad");
    if (!pad) return;
    pad.dataset.forward = forward.toFixed(3);
    pad.dataset.turn = turn.toFixed(3);
  }

  function setupPad() {
    const pad = $("pad"), knob = $("knob");
    // The stick is measured from the pad's centre as it was when pressed, in the viewport's
    // coordinates, which are the finger's. The page can move under a held finger: pressing
    // takes control, the banner's words change and the pad moves up by their lines (or the
    // page scrolls). Measured from where the pad is now, the finger's next twitch would read
    // as a new deflection it never made (a finger at the centre, the pad 100 px higher: full
    // reverse).
    let centre = null;
    const fromPointer = (e) => {
      const radius = centre.radius;
      let dx = (e.clientX - centre.x) / radius, dy = (e.clientY - centre.y) / radius;
      const len = Math.hypot(dx, dy);
      if (len > 1) { dx /= len; dy /= len; }
      setDeflection(Math.max(-1, Math.min(1, -dy)), Math.max(-1, Math.min(1, -dx)));
      knob.style.transform = `translate(${dx * (radius - 36)}px, ${dy * (radius - 36)}px)`;
    };
    pad.addEventListener("pointerdown", (e) => {
      const r = pad.getBoundingClientRect();
      centre = { x: r.left + r.width / 2, y: r.top + r.height / 2, radius: r.width / 2 };
      pad.setPointerCapture(e.pointerId);
      fromPointer(e);
      holdPad();
      e.preventDefault();
    });
    pad.addEventListener("pointermove", (e) => { if (padTimer && centre && e.buttons) fromPointer(e); });
    for (const end of ["pointerup", "pointercancel", "lostpointercapture"]) pad.addEventListener(end, () => stopPad());
    const arrows = { ArrowUp: [1, 0], ArrowDown: [-1, 0], ArrowLeft: [0, 1], ArrowRight: [0, -1] };
    const fromKeys = () => {
      let forward = 0, turn = 0;
      for (const k of keys) { forward += arrows[k][0]; turn += arrows[k][1]; }
      setDeflection(Math.max(-1, Math.min(1, forward)), Math.max(-1, Math.min(1, turn)));
    };
    pad.addEventListener("keydown", (e) => {
      if (!(e.key in arrows)) return;
      e.preventDefault();
      keys.add(e.key); fromKeys(); holdPad();
    });
    pad.addEventListener("keyup", (e) => {
      if (!(e.key in arrows)) return;
      keys.delete(e.key);
      if (keys.size === 0) stopPad(); else fromKeys();
    });
    pad.addEventListener("blur", () => stopPad());
    document.addEventListener("visibilitychange", () => { if (document.hidden) stopPad(true); });
    window.addEventListener("pagehide", () => stopPad(true));
    $("take-over").addEventListener("click", () => {
      takeOver = true;
      $("take-over").hidden = true;
      padSays("Hold the pad to take over");
    });
  }

  start();
})();
