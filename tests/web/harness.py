"""gonio-sim and goniod as real processes in a fresh temporary folder, for the browser tests and
bench/bench_web.py: the Python twin of tests/support/rig_harness.hpp (SimulatedRig). gonio-sim
starts first and writes the resolved rig file with its real ports; goniod starts on that file.
Both are waited for by their JSON ready lines (never a sleep) and stopped by their own pids.
And the headless Chromium the tests drive (Debian's chromium and chromium-driver, selenium)."""

import json
import os
import random
import re
import select
import shutil
import signal
import string
import subprocess
import tempfile
import time
import urllib.error
import urllib.request

READY_TIMEOUT = 20.0  # seconds: generous for a loaded machine under sanitizers

MONITOR_TABLE = """
[monitor]
transport = "tcp"
endpoint = "127.0.0.1:0"
identity = "GONIO,PD-300"
ranges = [2e-9, 2e-8, 2e-7, 2e-6, 2e-5, 2e-4, 2e-3]
gains = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
range_settle = 0.05
timeout = 2.0
ratio = 0.01
"""


def slowdown():
    """GONIO_TEST_TIMING_SLOWDOWN (>= 1): wall-clock bounds are stretched by it (sanitizer builds)."""
    try:
        return max(1.0, float(os.environ.get("GONIO_TEST_TIMING_SLOWDOWN", "1")))
    except ValueError:
        return 1.0


class Process:
    """A child whose stdout is read line by line (for its ready line) and whose stderr goes to a file."""

    def __init__(self, argv, log_path):
        self.log_path = log_path
        self.log = open(log_path, "ab")
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=self.log, stdin=subprocess.DEVNULL)
        self.buffer = b""

    def wait_for_json(self, predicate, timeout):
        """The first stdout line that is a JSON object satisfying `predicate`, or None."""
        deadline = time.monotonic() + timeout
        fd = self.proc.stdout.fileno()
        while time.monotonic() < deadline:
            while b"\n" in self.buffer:
                line, self.buffer = self.buffer.split(b"\n", 1)
                try:
                    obj = json.loads(line.decode("utf-8", "replace"))
                except ValueError:
                    continue
                if isinstance(obj, dict) and predicate(obj):
                    return obj
            ready, _, _ = select.select([fd], [], [], max(0.0, deadline - time.monotonic()))
            if not ready:
                break
            chunk = os.read(fd, 65536)
            if not chunk:
                return None  # exited
            self.buffer += chunk
        return None

    def running(self):
        return self.proc.poll() is None

    def stop(self, sig=signal.SIGTERM, grace=10.0):
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
            try:
                self.proc.wait(grace)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc.stdout.close()
        self.log.close()
        return self.proc.returncode

    def tail(self, size=2000):
        try:
            with open(self.log_path, "rb") as f:
                return f.read()[-size:].decode("utf-8", "replace")
        except OSError:
            return ""


class Rig:
    """gonio-sim + goniod in a temporary folder. `api_table` replaces the rig file's [api] table
    (e.g. to set estop_needs_token = false); `time_scale` is given to both."""

    def __init__(self, goniod, gonio_sim, source_dir, time_scale=50.0, api_table=None, seed=1):
        self.goniod_bin, self.sim_bin = goniod, gonio_sim
        self.time_scale = time_scale
        self.dir = tempfile.mkdtemp(prefix="gonio-web-")
        self.goniod = None
        self.sim = None
        self.goniod_starts = 0
        with open(os.path.join(source_dir, "rigs", "single-interface.toml")) as f:
            rig = f.read()
        rig = re.sub(r'endpoint = "127\.0\.0\.1:[0-9]+"', 'endpoint = "127.0.0.1:0"', rig)
        if "[monitor]" not in rig:
            rig += MONITOR_TABLE
        if api_table is not None:
            rig = re.sub(r"\[api\]\n(?:[^\[\n][^\n]*\n|\n)*", "[api]\n" + api_table.strip() + "\n\n", rig)
        self.source_rig = os.path.join(self.dir, "rig.toml")
        with open(self.source_rig, "w") as f:
            f.write(rig)
        self.rig_file = os.path.join(self.dir, "resolved.toml")
        self.db = os.path.join(self.dir, "gonio.db")
        self.command_log = os.path.join(self.dir, "commands.csv")
        self.token = "".join(random.SystemRandom().choice(string.ascii_letters + string.digits) for _ in range(32))
        self.token_file = os.path.join(self.dir, "goniod.token")
        fd = os.open(self.token_file, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        os.write(fd, (self.token + "\n").encode())
        os.close(fd)
        try:
            self.sim = Process([gonio_sim, "--rig", self.source_rig, "--time-scale", repr(time_scale), "--write-rig",
                                self.rig_file, "--command-log", self.command_log, "--seed", str(seed)],
                               os.path.join(self.dir, "gonio-sim.log"))
            self.sim_ready = self.sim.wait_for_json(lambda j: j.get("ready"), READY_TIMEOUT * slowdown())
            if not self.sim_ready:
                raise RuntimeError("gonio-sim gave no ready line; its stderr:\n" + self.sim.tail())
            self.start_goniod()
        except BaseException:
            self.close()
            raise

    def start_goniod(self):
        self.goniod_starts += 1
        self.goniod = Process([self.goniod_bin, "--rig", self.rig_file, "--db", self.db, "--listen",
                               getattr(self, "listen", "127.0.0.1:0"), "--token-file", self.token_file,
                               "--time-scale", repr(self.time_scale)], os.path.join(self.dir, "goniod.log"))
        ready = self.goniod.wait_for_json(lambda j: j.get("ready"), READY_TIMEOUT * slowdown())
        if not ready:
            raise RuntimeError("goniod gave no ready line; its stderr:\n" + self.goniod.tail())
        self.listen = ready["listen"]  # a restart listens on the same port: the page's address
        self.url = "http://" + self.listen

    def kill_goniod(self):
        """SIGKILL: goniod leaves its run as a crash does."""
        self.goniod.stop(signal.SIGKILL)

    def restart_goniod(self):
        if self.goniod and self.goniod.running():
            self.goniod.stop()
        self.start_goniod()

    def close(self):
        for p in (self.goniod, self.sim):
            if p:
                try:
                    p.stop()
                except Exception:
                    pass
        if not os.environ.get("GONIO_KEEP_TEST_DIR"):
            shutil.rmtree(self.dir, ignore_errors=True)

    # ------------------------------------------------------------ gonio-sim's record
    def sim_rig_time(self):
        """gonio-sim's rig clock now (its ready line's clock_start_ns on the machine's monotonic clock)."""
        return (time.monotonic_ns() - self.sim_ready["clock_start_ns"]) * 1e-9 * self.sim_ready["time_scale"]

    def commands(self):
        """gonio-sim's command log: [{rig_time, axis, unit, target_deg, kind}] (kind move | home | stop)."""
        rows = []
        try:
            with open(self.command_log) as f:
                for line in f:
                    parts = line.strip().split(",")
                    if len(parts) != 5 or parts[0] == "rig_time":
                        continue
                    rows.append({"rig_time": float(parts[0]), "axis": parts[1], "unit": int(parts[2]),
                                 "target_deg": float(parts[3]), "kind": parts[4]})
        except FileNotFoundError:
            pass
        return rows

    def axes(self):
        return [a["name"] for a in self.get("/v1/rig")[1]["axis"]]

    # ------------------------------------------------------------ HTTP
    def request(self, method, path, body=None, token=True, raw=False):
        data = None
        headers = {}
        if body is not None:
            data = json.dumps(body).encode()
            headers["Content-Type"] = "application/json"
        if token:
            headers["Authorization"] = "Bearer " + self.token
        req = urllib.request.Request(self.url + path, data=data, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=30) as res:
                payload, status, head = res.read(), res.status, dict(res.headers)
        except urllib.error.HTTPError as e:
            payload, status, head = e.read(), e.code, dict(e.headers)
        if raw:
            return status, payload, head
        try:
            return status, json.loads(payload) if payload else None
        except ValueError:
            return status, payload.decode("utf-8", "replace")

    def get(self, path, **kw):
        return self.request("GET", path, token=False, **kw)

    def post(self, path, body=None, **kw):
        return self.request("POST", path, body, **kw)

    def submit(self, plan_toml, name="plan.toml"):
        status, body = self.post("/v1/runs", {"plan_toml": plan_toml, "plan_name": name})
        if status != 201:
            raise RuntimeError(f"plan refused ({status}): {body}")
        return body["id"]

    def samples(self, run):
        out, after = [], None
        while True:
            status, body = self.get(f"/v1/runs/{run}/samples?limit=10000" + (f"&after={after}" if after is not None else ""))
            if status != 200:
                raise RuntimeError(f"samples of run {run}: {status} {body}")
            out += body["samples"]
            if body["next"] is None:
                return out
            after = body["next"]

    def wait_for(self, what, predicate, timeout):
        """Polls predicate() (a condition, not a delay: the API has no blocking wait) until it is
        truthy; returns its value or raises naming `what`."""
        deadline = time.monotonic() + timeout * slowdown()
        while True:
            value = predicate()
            if value:
                return value
            if time.monotonic() > deadline:
                raise AssertionError(f"timed out after {timeout * slowdown():.0f} s waiting for {what}")
            time.sleep(0.02)

    def wait_for_state(self, run, states, timeout=60):
        return self.wait_for(f"run {run} to be {states}",
                             lambda: (lambda r: r if r.get("state") in states else None)(self.get(f"/v1/runs/{run}")[1]),
                             timeout)


def chromium(user_data_dir, width=1280, height=800):
    """Debian's chromium, headless, through chromium-driver: no downloads, a fresh profile, the
    browser's console kept (goog:loggingPrefs) so the tests can read every error."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or "/usr/bin/chromium"
    for arg in ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                "--disable-component-update", "--disable-sync", "--no-first-run", "--disable-dev-shm-usage",
                f"--user-data-dir={user_data_dir}", f"--window-size={width},{height}"]:
        options.add_argument(arg)
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    service = Service(shutil.which("chromedriver") or "/usr/bin/chromedriver")
    return webdriver.Chrome(service=service, options=options)
