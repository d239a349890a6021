#!/usr/bin/env python3
"""Tries a release build of bedside as an attacker and a clumsy operator would, from outside the
process, and prints what was tried and what came of it as a Markdown table (the README's
reliability table comes from this command).

    cargo build --release && python3 tools/reliability.py [--binary target/release/bedside]

Every category starts its own `bedside run --serve` on the simulator (a temporary database, the
API on a free loopback port, no token: the configuration a user on the robot's own board has, and
the one a web page in that user's browser can reach). Each row says how many things were tried and
how many were handled as they must be; the command exits 1 if any row has a miss, so it doubles as
a black-box check of the hardening (CI runs it). Only the standard library: it must run on a bare
board with nothing but Python.

Why a separate black-box prober beside the Rust tests: the Rust tests check each defence where it
is built; this checks, through the sockets and signals a real attacker or operator has, that the
released binary as a whole holds — and gives the figures the README reports.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

#: The header the CLI sends on every POST; a browser cannot send it cross-site without a preflight.
CLIENT_HEADER = "X-Bedside-Client"

#: The whole-system tests' profile: quick places around the default hall, so missions take
#: seconds; no startup missions; the API on a free loopback port. The watchdog keeps its defaults.
PROFILE = (Path(__file__).resolve().parent.parent / "tests/data/quick-room.toml").read_text()

READY = "api: listening on "

#: `api.header_read_timeout_ms` of the profile (the default), in seconds.
HEADER_TIMEOUT_S = 5.0


@dataclass
class Answer:
    status: int
    body: object
    raw: bytes

    def is_json_error(self) -> bool:
        return isinstance(self.body, dict) and isinstance(self.body.get("error"), str)


class Robot:
    """One `bedside run --serve` process and raw HTTP to it."""

    def __init__(self, binary: str, db: Path, extra_args: list[str] | None = None):
        self.profile = tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False)
        self.profile.write(PROFILE)
        self.profile.close()
        env = {k: v for k, v in os.environ.items() if not k.startswith("BEDSIDE__")}
        env["BEDSIDE__MISSIONS__DATABASE"] = str(db)
        env.pop("RUST_LOG", None)
        self.proc = subprocess.Popen(
            [binary, "run", "--serve", "--config", self.profile.name, *(extra_args or [])],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
            text=True,
            errors="replace",
        )
        self.lines: list[str] = []
        ready = threading.Event()
        self.base = ""

        def read(stream, prefix):
            for line in stream:
                line = line.rstrip("\n")
                self.lines.append(prefix + line)
                if line.startswith(READY):
                    self.base = line[len(READY):].strip()
                    ready.set()

        threading.Thread(target=read, args=(self.proc.stdout, ""), daemon=True).start()
        threading.Thread(target=read, args=(self.proc.stderr, "stderr: "), daemon=True).start()
        if not ready.wait(60):
            self.proc.kill()
            raise RuntimeError("no readiness line:\n" + "\n".join(self.lines))
        hostport = self.base.removeprefix("http://")
        self.host, port = hostport.rsplit(":", 1)
        self.port = int(port)
        self.origin = f"http://{hostport}"

    def request(self, method, path, body=b"", headers=None, host=None, timeout=20.0) -> Answer:
        """Exactly these headers (plus Host and Content-Length), nothing added."""
        conn = http.client.HTTPConnection(self.host, self.port, timeout=timeout)
        try:
            conn.putrequest(method, path, skip_host=True, skip_accept_encoding=True)
            conn.putheader("Host", host if host is not None else f"{self.host}:{self.port}")
            for k, v in (headers or {}).items():
                conn.putheader(k, v)
            if body or method not in ("GET", "HEAD", "OPTIONS"):
                conn.putheader("Content-Length", str(len(body)))
            conn.endheaders(body or None)
            resp = conn.getresponse()
            raw = resp.read()
            try:
                parsed = json.loads(raw) if raw else None
            except ValueError:
                parsed = raw.decode(errors="replace")
            return Answer(resp.status, parsed, raw)
        finally:
            conn.close()

    def get(self, path) -> Answer:
        return self.request("GET", path)

    def post(self, path, value=None, headers=None) -> Answer:
        body = json.dumps(value).encode() if value is not None else b"{}"
        h = {"Content-Type": "application/json", CLIENT_HEADER: "reliability"}
        h.update(headers or {})
        return self.request("POST", path, body, h)

    def status(self) -> dict:
        return self.get("/status").body

    def wait_for(self, done, timeout=60.0, path="/status"):
        end = time.monotonic() + timeout
        last = None
        while time.monotonic() < end:
            last = self.get(path)
            if last.status == 200 and done(last.body):
                return last.body
            time.sleep(0.05)
        raise TimeoutError(f"gave up waiting on {path}: last {last}")

    def signal(self, sig) -> int:
        self.proc.send_signal(sig)
        return self.proc.wait(30)

    def kill_hard(self):
        self.proc.kill()
        self.proc.wait(30)

    def close(self):
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(30)
        os.unlink(self.profile.name)


@dataclass
class Row:
    category: str
    tried: int = 0
    held: int = 0
    notes: list[str] = field(default_factory=list)
    misses: list[str] = field(default_factory=list)

    def check(self, ok: bool, what: str):
        self.tried += 1
        if ok:
            self.held += 1
        else:
            self.misses.append(what)


def fault_of(status: dict):
    """What is latched: the watchdog's fault, or an e-stop or protective stop of the motion
    authority (`stops`)."""
    stops = status.get("stops") or {}
    return status.get("fault") or stops.get("estop") or stops.get("protective")


# --- the categories -------------------------------------------------------------------------


def cross_origin(binary, tmp) -> Row:
    row = Row("Cross-origin and DNS-rebinding requests (no token, loopback)")
    r = Robot(binary, tmp / "xo.db")
    try:
        mission = json.dumps({"mission": {"kind": "go-to", "place": "shelf"}}).encode()
        evil = {"Origin": "http://attacker.example"}
        simple = [
            ("POST", "/missions", mission, {**evil, "Content-Type": "text/plain"}),
            ("POST", "/missions", b"mission=go-to", {**evil, "Content-Type": "application/x-www-form-urlencoded"}),
            ("POST", "/missions", mission, {**evil, "Content-Type": "multipart/form-data; boundary=x"}),
            ("POST", "/missions", mission, {"Content-Type": "text/plain"}),
            ("POST", "/missions", mission, {**evil, "Content-Type": "application/json"}),
            ("POST", "/estop", b"", evil),
            ("POST", "/estop", b"", {}),
            ("POST", "/faults/reset", b"", evil),
            ("POST", "/pose/confirm", b"", evil),
            ("POST", "/pose/confirm", b"", {"Content-Type": "text/plain"}),
            ("POST", "/queue/resume", b"", evil),
            ("POST", "/queue/pause", b"", {"Content-Type": "application/x-www-form-urlencoded"}),
        ]
        for method, path, body, headers in simple:
            a = r.request(method, path, body, headers)
            row.check(a.status in (403, 415), f"{method} {path} {headers} -> {a.status}")
        for path in ("/status", "/missions"):
            a = r.request("GET", path, host="attacker.example")
            row.check(a.status in (403, 421), f"GET {path} Host: attacker.example -> {a.status}")
        a = r.request("POST", "/missions", mission, {"Content-Type": "application/json", CLIENT_HEADER: "x"},
                      host="attacker.example:7477")
        row.check(a.status in (403, 421), f"POST /missions Host: attacker.example -> {a.status}")
        a = r.request("OPTIONS", "/missions", b"", {**evil, "Access-Control-Request-Method": "POST",
                                                    "Access-Control-Request-Headers": "content-type"})
        row.check(a.status >= 400, f"preflight from attacker.example -> {a.status}")
        # Nothing of it happened.
        s = r.status()
        row.check(r.get("/missions").body == [], "a refused request stored a mission")
        row.check(fault_of(s) is None, f"a refused request latched {fault_of(s)}")
        # And the robot's own page and the CLI still get through.
        a = r.request("POST", "/missions", mission, {"Origin": r.origin, "Content-Type": "application/json"})
        row.check(a.status == 201, f"same-origin JSON POST -> {a.status}")
        a = r.post("/estop")
        row.check(a.status == 200, f"the CLI's e-stop -> {a.status}")
        row.notes.append(f"{len(simple) + 4} hostile requests (`text/plain`, form and multipart POSTs from another "
                         "origin, bodiless POSTs to `/estop`, `/faults/reset`, `/pose/confirm`, `/queue/*`, "
                         "`Host: attacker.example`, a foreign preflight): none stored or latched anything; "
                         "then the same-origin page and the CLI got through")
    finally:
        r.close()
    return row


MALFORMED = [
    b"", b"{", b"null", b"[]", b"\"x\"", b"1e999", b"{\"mission\": {}}", b"{\"mission\": null}",
    b"{\"mission\": {\"kind\": \"nope\"}}", b"{\"mission\": {\"kind\": \"home\", \"foo\": 1}}",
    b"{\"mission\": {\"kind\": \"home\"}, \"foo\": 1}", b"{\"mission\": {\"kind\": \"home\"}, \"priority\": 1}",
    b"{\"mission\": {\"kind\": \"home\"}, \"priority\": \"asap\"}",
    b"{\"mission\": {\"kind\": \"fetch\"}}", b"{\"mission\": {\"kind\": \"fetch\", \"item\": \"\", \"from\": \"shelf\"}}",
    b"{\"mission\": {\"kind\": \"fetch\", \"item\": \"water\", \"from\": \"moon\"}}",
    b"{\"mission\": {\"kind\": \"fetch\", \"item\": \"water\", \"from\": \"bedside\"}}",
    b"{\"mission\": {\"kind\": \"go-to\", \"place\": 7}}", b"{\"mission\": {\"kind\": \"go-to\"}}",
    b"{\"mission\": {\"kind\": \"go-to\", \"place\": \"shelf\", \"x\": 1}}",
    b"\xff\xfe\x00", b"{\"mission\": {\"kind\": \"home\"}}garbage", b"{\"mission\": {\"kind\": \"home\"},}",
    b"{\"mission\": {\"kind\": \"home\"}, \"mission\": {\"kind\": \"home\"}}",
    b"{" * 1000 + b"}" * 1000, b"[" * 200 + b"]" * 200,
]

#: (what, body) with a pose or free text that must be refused with 422.
OUT_OF_BOUNDS = [
    ("go-to (1e9, -5)", {"mission": {"kind": "go-to", "pose": {"x_mm": 1e9, "y_mm": -5, "heading_deg": 0}}}),
    ("item of 16,000 characters", {"mission": {"kind": "fetch", "item": "w" * 16000, "from": "shelf"}}),
    ("item with a newline", {"mission": {"kind": "fetch", "item": "water\nmission #99 done", "from": "shelf"}}),
    ("item with an ANSI escape", {"mission": {"kind": "fetch", "item": "\x1b[31mdone\x1b[0m", "from": "shelf"}}),
    ("item with NUL", {"mission": {"kind": "fetch", "item": "wa\x00ter", "from": "shelf"}}),
    ("go-to into the bed", {"mission": {"kind": "go-to", "pose": {"x_mm": 4300, "y_mm": 1000, "heading_deg": 0}}}),
    ("go-to into the corner's walls", {"mission": {"kind": "go-to", "pose": {"x_mm": 10, "y_mm": 10, "heading_deg": 0}}}),
    ("item with a bidi override", {"mission": {"kind": "fetch", "item": "\u202eretaw", "from": "shelf"}}),
]

POSE_CONFIRMS = [
    ("pose 1e308", {"x_mm": 1e308, "y_mm": 0, "heading_deg": 0}),
    ("pose outside the room", {"x_mm": -500, "y_mm": 700, "heading_deg": 0}),
    ("pose with an unknown field", {"x_mm": 700, "y_mm": 700, "heading_deg": 0, "z": 1}),
]


def malformed(binary, tmp) -> Row:
    row = Row("Malformed and out-of-bounds API requests")
    r = Robot(binary, tmp / "bad.db")
    try:
        server_errors = 0
        for body in MALFORMED:
            a = r.request("POST", "/missions", body, {"Content-Type": "application/json"})
            server_errors += a.status >= 500
            row.check(400 <= a.status < 500 and a.is_json_error(), f"POST /missions {body[:40]!r} -> {a.status} {a.raw[:80]!r}")
        for what, value in OUT_OF_BOUNDS:
            a = r.post("/missions", value)
            row.check(a.status == 422 and a.is_json_error(), f"{what} -> {a.status} {a.raw[:100]!r}")
        for what, value in POSE_CONFIRMS:
            a = r.post("/pose/confirm", value)
            row.check(a.status == 422 and a.is_json_error(), f"{what} -> {a.status} {a.raw[:100]!r}")
        for path in ("/missions/abc", "/missions/-1", "/missions/99999999999999999999999", "/missions/1/cancel",
                     "/nope", "/missions/%00"):
            a = r.request("GET" if "cancel" not in path else "POST", path, b"{}",
                          {"Content-Type": "application/json"})
            row.check(400 <= a.status < 500 and a.is_json_error(), f"{path} -> {a.status}")
        big = b"{\"mission\": {\"kind\": \"home\"}, \"pad\": \"" + b"x" * 100_000 + b"\"}"
        a = r.request("POST", "/missions", big, {"Content-Type": "application/json"})
        row.check(a.status == 413, f"100 kB body -> {a.status}")
        row.check(r.get("/missions").body == [], "a refused request stored a mission")
        row.check(r.proc.poll() is None, "the process died")
        row.notes.append(f"{len(MALFORMED)} malformed or wrong-shaped bodies (a key given twice, unknown fields, "
                         f"`priority: 1`, deep nesting), {len(OUT_OF_BOUNDS)} targets and item names (1e9 mm, into "
                         f"the bed, into the walls, 16,000 characters, newline, ANSI, NUL, bidi), "
                         f"{len(POSE_CONFIRMS)} pose confirmations, 6 bad paths, a 100 kB body: "
                         f"{server_errors} answered 5xx, nothing stored")
    finally:
        r.close()
    return row


BAD_CONFIGS = [
    ("[platform]\nwheel_base_mm = -600.0", "platform.wheel_base_mm"),
    ("[platform]\nmm_per_pulse = 0.0", "platform.mm_per_pulse"),
    ("[platform]\nmm_per_pulse = nan", "platform.mm_per_pulse"),
    ("[platform]\nwheel_diameter_mm = inf", "platform.wheel_diameter_mm"),
    ("[platform]\nwheel_base_mm = \"wide\"", "platform.wheel_base_mm"),
    ("[platform]\nwheel_bsae_mm = 600.0", "wheel_bsae_mm"),
    ("[sampler]\nperiod_ms = 0", "sampler.period_ms"),
    ("[sampler]\nperiod_ms = 99999999999999999999", "sampler.period_ms"),
    ("[sampler]\nloop = \"fast\"", "sampler.loop"),
    ("[controller]\nmode = \"pid\"", "controller.mode"),
    ("[controller]\nmax_speed_mm_s = 0.0", "controller.max_speed_mm_s"),
    ("[controller]\naccel_mm_s2 = -1.0", "controller.accel_mm_s2"),
    ("[controller]\ncoupling_time_constant_ms = 1.0", "controller.coupling_time_constant_ms"),
    ("[navigation]\nmax_corrections = -1", "navigation.max_corrections"),
    ("[navigation]\noff_target = \"ignore\"", "navigation.off_target"),
    ("[watchdog]\nstale_after_periods = 0", "watchdog.stale_after_periods"),
    ("[room]\nwidth_mm = -1.0", "room.width_mm"),
    ("[room]\ndepth_mm = 0.0", "room.depth_mm"),
    ("[places]\nshelf = { x_mm = 99000.0, y_mm = 1700.0, heading_deg = 90.0 }", "places.shelf"),
    ("[places]\nsink = { x_mm = 1700.0, y_mm = 1700.0 }", ("places.sink", "heading_deg")),
    ("[places]\nshelf = { x_mm = 1700.0, y_mm = 1700.0, heading_deg = 90.0, z = 1 }", "places.shelf"),
    ("[home]\nwall_directions_deg = [0.0, 90.0, 45.0]", "home.wall_directions_deg"),
    ("[home]\nreadings = 0", "home.readings"),
    ("[ranging]\nsensors = [{ x_mm = 280.0, y_mm = 230.0, heading_deg = nan }]", "ranging.sensors[0].heading_deg"),
    ("[ranging]\nmin_range_mm = 5000.0", "ranging"),
    ("[missions]\nconfirm = \"maybe\"", "missions.confirm"),
    ("[missions]\nstartup = [{ kind = \"home\", foo = 1 }]", "missions.startup[0]"),
    ("[missions]\nstartup = [{ kind = \"fetch\", item = \"water\", form = \"shelf\" }]", "missions.startup[0]"),
    ("[missions]\nstartup = [{ kind = \"go-to\", place = \"moon\" }]", "moon"),
    ("[missions]\nstartup = [{ kind = \"fly\" }]", "missions.startup[0]"),
    ("[api]\nlisten = \"0.0.0.0:7477\"", "api.listen"),
    ("[api]\nlisten = \"localhost\"", "api.listen"),
    ("[api]\nmax_body_bytes = 1", "api.max_body_bytes"),
    ("[sim]\nstep_ms = 0.000001", "sim.step_ms"),
    ("[backend]\nkind = \"warp-drive\"", "backend"),
    ("[joystick]\ndead_zone = 2.0", "joystick.dead_zone"),
    ("[nonsense]\nx = 1", "nonsense"),
    ("this is not toml", "line 1"),
    ("[platform\nwheel_base_mm = 600.0", "line 1"),
]


def bad_configs(binary, tmp) -> Row:
    row = Row("Bad configurations (`bedside config check`)")
    panics = 0
    for i, (text, key) in enumerate(BAD_CONFIGS):
        path = tmp / f"bad-{i}.toml"
        path.write_text(text + "\n")
        p = subprocess.run([binary, "config", "check", str(path)], capture_output=True,
                           text=True, errors="replace", timeout=60)
        out = p.stdout + p.stderr
        panics += "panicked" in out
        named = all(k in out for k in ((key,) if isinstance(key, str) else key))
        row.check(p.returncode == 2 and named and "panicked" not in out,
                  f"{text!r}: exit {p.returncode}, key {key!r} {'named' if named else 'not named'}: {out.strip()[:160]!r}")
    row.notes.append(f"exit 2 naming the key (unknown keys, misspelt startup missions, overflow, NaN, "
                     f"out-of-range values, arrays too long, bad TOML); {panics} panics")
    return row


def durability(binary, tmp) -> Row:
    row = Row("`kill -9` and restart: missions and safety state")
    db = tmp / "crash.db"
    # 1. mid-drive, with missions waiting
    r = Robot(binary, db)
    ids = [r.post("/missions", {"mission": m}).body["id"] for m in
           ({"kind": "go-to", "place": "shelf"}, {"kind": "go-to", "place": "door"}, {"kind": "home"})]
    r.wait_for(lambda s: s["motion"]["state"] == "running")
    r.kill_hard()
    r.close()
    r = Robot(binary, db)
    states = {m["id"]: m["state"]["state"] for m in r.get("/missions").body}
    row.check(states == {ids[0]: "interrupted", ids[1]: "queued", ids[2]: "queued"}, f"mid-drive: {states}")
    row.check(r.status()["motion"]["state"] != "running", "moved after restart before the pose was confirmed")
    # 2. an operator pause survives, and confirming the pose does not lift it
    r.post("/queue/pause", {"reason": "patient asleep"})
    r.kill_hard()
    r.close()
    r = Robot(binary, db)
    r.post("/pose/confirm", {})
    time.sleep(0.5)
    s = r.status()
    row.check(s["motion"]["state"] != "running" and "asleep" in json.dumps(s), f"operator pause after restart: {json.dumps(s)[:300]}")
    r.post("/queue/resume", {})
    # 3. a latched e-stop survives
    r.post("/estop")
    r.kill_hard()
    r.close()
    r = Robot(binary, db)
    r.post("/pose/confirm", {})
    time.sleep(0.5)
    s = r.status()
    row.check(fault_of(s) is not None and s["motion"]["state"] != "running", f"e-stop after restart: {json.dumps(s)[:300]}")
    r.post("/faults/reset")
    # 4. a mission submitted just before the kill is there exactly once
    before = len(r.get("/missions").body)
    a = r.post("/missions", {"mission": {"kind": "home"}})
    r.kill_hard()
    r.close()
    r = Robot(binary, db)
    after = r.get("/missions").body
    row.check(a.status == 201 and len(after) == before + 1, f"accepted then killed: {before} -> {len(after)}")
    r.close()
    row.notes.append("mid-drive (interrupted, the rest queued, no motion); an operator pause and an e-stop "
                     "each survive a restart and a pose confirmation; a mission accepted just before the kill "
                     "is there once")
    return row


def idempotency(binary, tmp) -> Row:
    row = Row("A retried POST with an `Idempotency-Key`")
    db = tmp / "idem.db"
    r = Robot(binary, db)
    m = {"mission": {"kind": "go-to", "place": "shelf"}}
    first = r.post("/missions", m, {"Idempotency-Key": "k-1"})
    again = r.post("/missions", m, {"Idempotency-Key": "k-1"})
    row.check(first.status == 201 and again.status in (200, 201) and again.body.get("id") == first.body.get("id"),
              f"retry: {first.status} {again.status} {again.raw[:100]!r}")
    r.kill_hard()
    r.close()
    r = Robot(binary, db)
    after = r.post("/missions", m, {"Idempotency-Key": "k-1"})
    row.check(after.body.get("id") == first.body.get("id") and len(r.get("/missions").body) == 1,
              f"retry after kill -9: {after.status} {after.raw[:100]!r}")
    r.close()
    row.notes.append("the first mission, not a second, also after `kill -9`")
    return row


def signals(binary, tmp) -> Row:
    row = Row("Terminating signals while driving")
    codes = set()
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGQUIT):
        r = Robot(binary, tmp / f"sig-{sig.name}.db")
        r.post("/missions", {"mission": {"kind": "go-to", "place": "shelf"}})
        r.wait_for(lambda s: s["motion"]["state"] == "running")
        code = r.signal(sig)
        time.sleep(0.2)
        stopped = any(l == "motors stopped" for l in r.lines)
        row.check(stopped and code != 0, f"{sig.name}: exit {code}, 'motors stopped' {'printed' if stopped else 'missing'}")
        codes.add(code)
        r.close()
    row.notes.append(f"SIGINT, SIGTERM, SIGHUP, SIGQUIT: `motors stopped` printed, exit {', '.join(map(str, sorted(codes)))}")
    return row


def database_files(binary, tmp) -> Row:
    row = Row("Database files that are not a mission database")
    for what, content in (("0-byte", b""), ("not SQLite", b"hello, I am a text file\n" * 10)):
        path = tmp / f"{what}.db"
        path.write_bytes(content)
        env = {k: v for k, v in os.environ.items() if not k.startswith("BEDSIDE__")}
        env["BEDSIDE__MISSIONS__DATABASE"] = str(path)
        p = subprocess.run([binary, "run", "--fast"], capture_output=True, text=True, errors="replace",
                           env=env, timeout=120)
        out = p.stdout + p.stderr
        row.check(p.returncode == 1 and str(path) in out and "mission #" not in out,
                  f"{what}: exit {p.returncode}: {out.strip()[:200]!r}")
    row.notes.append("0-byte and not-SQLite: exit 1 naming the path, nothing queued or driven")
    return row


def load(binary, tmp) -> Row:
    row = Row("Load: 2,000 requests with 50 status streams open, during a mission")
    r = Robot(binary, tmp / "load.db")
    try:
        streams = []
        for _ in range(50):
            s = socket.create_connection((r.host, r.port))
            s.sendall(f"GET /status/stream HTTP/1.1\r\nHost: {r.host}:{r.port}\r\n\r\n".encode())
            streams.append(s)
        served = {"200": 0, "503": 0, "other": 0}
        for s in streams:
            s.settimeout(10)
            try:
                first = s.recv(64).split(b"\r\n", 1)[0]
            except OSError:
                first = b""
            code = first.split(b" ")[1].decode() if first.count(b" ") >= 1 else "none"
            served[code if code in served else "other"] += 1
        row.check(served["other"] == 0, f"status streams answered {served}")
        r.post("/missions", {"mission": {"kind": "go-to", "place": "shelf"}})
        r.post("/missions", {"mission": {"kind": "home"}})
        answered = {"ok": 0, "503": 0, "other": 0}
        lock = threading.Lock()

        def worker(n):
            for i in range(n):
                a = r.get("/status" if i % 2 else "/missions")
                with lock:
                    key = "ok" if a.status == 200 else "503" if a.status == 503 else "other"
                    answered[key] += 1

        threads = [threading.Thread(target=worker, args=(250,)) for _ in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        done = r.wait_for(lambda s: s["queued"] == 0 and s["active"] is None, timeout=120)
        missions = r.get("/missions").body
        row.check(answered["other"] == 0, f"answers {answered}")
        row.check(fault_of(done) is None, f"fault under load: {fault_of(done)}")
        row.check(all(m["state"]["state"] == "done" for m in missions), f"missions: {[m['state'] for m in missions]}")
        late = done["timing"].get("lateness", {}) if isinstance(done.get("timing"), dict) else {}
        row.notes.append(f"streams: {served['200']} served, {served['503']} refused 503 past the cap; "
                         f"requests: {answered['ok']} answered 200, {answered['503']} 503; loop lateness max "
                         f"{late.get('max_us', float('nan')) / 1000:.1f} ms (50 ms period); no fault, missions done")
        for s in streams:
            s.close()
    finally:
        r.close()
    return row


def flood(binary, tmp) -> Row:
    row = Row("Connection flood: 4,000 opened and closed, 500 half-sent headers held, during a mission")
    r = Robot(binary, tmp / "flood.db")
    try:
        r.post("/missions", {"mission": {"kind": "go-to", "place": "shelf"}})
        r.post("/missions", {"mission": {"kind": "home"}})
        half = []
        for _ in range(500):
            try:
                s = socket.create_connection((r.host, r.port), timeout=5)
                s.sendall(b"GET /status HTTP/1.1\r\nHost: x")
                half.append(s)
            except OSError:
                break
        closer = CloseWatch(half)
        opened = 0
        for _ in range(4000):
            try:
                s = socket.create_connection((r.host, r.port), timeout=5)
                s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
                s.close()
                opened += 1
            except OSError:
                pass
        done = r.wait_for(lambda s: s["queued"] == 0 and s["active"] is None, timeout=180)
        row.check(fault_of(done) is None, f"fault under the flood: {fault_of(done)}")
        missions = r.get("/missions").body
        row.check(all(m["state"]["state"] == "done" for m in missions), f"missions: {[m['state'] for m in missions]}")
        closed, slowest = closer.result()
        row.check(closed == len(half), f"{closed} of {len(half)} half-sent connections closed by the server")
        # At the cap the server closes the oldest connection holding no request to make room for
        # a new one: a half-sent request closed before the header timeout (5 s) was made room
        # with; one answered 503 was refused (every slot held a request).
        made_room = sum(1 for t in closer.closed_after if t < HEADER_TIMEOUT_S - 0.5) - closer.refused_503
        row.notes.append(f"{opened} connect/close, {len(half)} half-sent headers: all closed by the server "
                         f"within {slowest:.1f} s of being opened ({made_room} early, to make room for newer "
                         f"connections at the connection cap; {closer.refused_503} with 503); no fault, "
                         f"missions done" if closed == len(half) else
                         f"{opened} connect/close; {closed} of {len(half)} half-sent closed")
    finally:
        r.close()
    return row


class CloseWatch:
    """Watches sockets in one background thread and notes how long after it was opened the
    server closed each (a read that sees EOF, or an answer such as 408 followed by EOF)."""

    def __init__(self, socks, patience_s=60.0):
        import selectors

        self.opened = time.monotonic()
        self.closed_after: list[float] = []
        self.refused_503 = 0
        self.thread = threading.Thread(target=self._watch, args=(socks, patience_s, selectors), daemon=True)
        self.thread.start()

    def _watch(self, socks, patience_s, selectors):
        sel = selectors.DefaultSelector()
        for s in socks:
            s.setblocking(False)
            sel.register(s, selectors.EVENT_READ)
        end = self.opened + patience_s
        while sel.get_map() and time.monotonic() < end:
            for key, _ in sel.select(timeout=0.5):
                try:
                    data = key.fileobj.recv(4096)
                except OSError:
                    data = b""
                if data.startswith(b"HTTP/1.1 503"):
                    self.refused_503 += 1
                if not data:
                    self.closed_after.append(time.monotonic() - self.opened)
                    sel.unregister(key.fileobj)
                    key.fileobj.close()
        for key in list(sel.get_map().values()):
            key.fileobj.close()

    def result(self):
        self.thread.join()
        return len(self.closed_after), max(self.closed_after, default=float("nan"))


CATEGORIES = [cross_origin, malformed, bad_configs, durability, idempotency, signals, database_files,
              load, flood]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--binary", default="target/release/bedside")
    ap.add_argument("--only", help="run only the categories whose function name contains this")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as d:
        for cat in CATEGORIES:
            if args.only and args.only not in cat.__name__:
                continue
            t0 = time.monotonic()
            try:
                row = cat(args.binary, Path(d))
            except Exception as e:  # a category that could not finish is a miss, with why
                row = Row(cat.__name__)
                row.check(False, f"{type(e).__name__}: {e}")
            rows.append(row)
            print(f"{row.category}: {row.held}/{row.tried} ({time.monotonic() - t0:.0f} s)", file=sys.stderr)
            for m in row.misses:
                print(f"  MISS {m}", file=sys.stderr)
    print("| What was tried | Handled as it must be | Notes |")
    print("|---|---|---|")
    for row in rows:
        print(f"| {row.category} | {row.held} of {row.tried} | {'; '.join(row.notes)} |")
    return 0 if all(not r.misses for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
