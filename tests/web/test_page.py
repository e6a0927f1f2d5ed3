"""goniod's web page in a real browser (issue 14): Debian's chromium, headless, driven by
chromium-driver through selenium, against goniod + gonio-sim started by harness.py. One browser
for the whole file; each test starts its own rig (a fresh database).

  python3 test_page.py --goniod PATH --gonio-sim PATH --source-dir DIR --shots DIR

The page exposes what its plot holds as window.gonio (plotted: the measured points dygraphs drew
in its last draw; samples: the stored samples the page has read). Every wait is on a condition
(the page's DOM, the API, gonio-sim's command log), never a fixed sleep."""

import argparse
import os
import re
import shutil
import signal
import sys
import tempfile
import time
import unittest

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import harness  # noqa: E402

ARGS = None
HERE = os.path.dirname(os.path.abspath(__file__))
PLAN_TWO = os.path.join(HERE, "plans", "two-incidences.toml")  # 23 points, every one positive
PLAN_LONG = os.path.join(HERE, "plans", "long.toml")           # 41 points


def read(path):
    with open(path) as f:
        return f.read()


def network_error(entry):
    """A console line the browser writes for a request that failed (goniod down on purpose)."""
    return "ERR_CONNECTION_REFUSED" in entry["message"] or "ERR_CONNECTION_RESET" in entry["message"] \
        or "ERR_EMPTY_RESPONSE" in entry["message"] or entry.get("source") == "network"


class WebPage(unittest.TestCase):
    @classmethod
    def setUpClass(cls):
        cls.profile = tempfile.mkdtemp(prefix="gonio-chromium-")
        cls.browser = harness.chromium(cls.profile)
        cls.browser.set_script_timeout(10)

    @classmethod
    def tearDownClass(cls):
        cls.browser.quit()
        shutil.rmtree(cls.profile, ignore_errors=True)

    def setUp(self):
        self.rigs = []
        self.started = time.monotonic()
        self.viewport(1280, 800)
        self.console()  # what an earlier test's page logged is not this test's

    def tearDown(self):
        self.browser.get("about:blank")  # the page stops following before its goniod stops
        for rig in self.rigs:
            rig.close()
        print(f"{self.id().split('.')[-1]}: {time.monotonic() - self.started:.1f} s", flush=True)

    # ------------------------------------------------------------ helpers
    def rig(self, **options):
        rig = harness.Rig(ARGS.goniod, ARGS.gonio_sim, ARGS.source_dir, **options)
        self.rigs.append(rig)
        return rig

    def viewport(self, width, height):
        self.browser.execute_cdp_cmd("Emulation.setDeviceMetricsOverride",
                                     {"width": width, "height": height, "deviceScaleFactor": 1, "mobile": False})

    def js(self, script, *args):
        return self.browser.execute_script(script, *args)

    def find(self, element_id):
        return self.browser.find_element("id", element_id)

    def text(self, element_id):
        return self.js("const e = document.getElementById(arguments[0]); return e ? e.textContent : ''", element_id)

    def wait(self, what, predicate, timeout=30):
        deadline = time.monotonic() + timeout * harness.slowdown()
        while True:
            value = predicate()
            if value:
                return value
            if time.monotonic() > deadline:
                self.shot("timeout")
                self.fail(f"timed out after {timeout * harness.slowdown():.0f} s waiting for {what}")
            time.sleep(0.02)

    def stats(self):
        return self.js("return window.gonio ? {plotted: window.gonio.plotted, samples: window.gonio.samples, "
                       "fitLines: window.gonio.fitLines} : null") or {"plotted": -1, "samples": -1, "fitLines": 0}

    def console(self):
        return self.browser.get_log("browser")

    def errors(self, entries, allow_network=False):
        return [e for e in entries if e["level"] == "SEVERE" and not (allow_network and network_error(e))]

    def open_page(self, rig, token=None, run=None):
        self.console()  # drain: what a page of another rig logged is not this one's
        self.browser.get(rig.url + "/" + (f"#run={run}" if run else ""))
        self.wait("the page to read the rig", lambda: "single-interface" in self.text("rig-name"))
        if token:
            self.find("token-input").send_keys(token)
            self.find("token-use").click()
            self.wait("the token to be kept", lambda: "controls on" in self.text("token-state"))
        if run:
            self.wait(f"run {run} to open", lambda: self.text("run-title").startswith(f"run {run}:"))

    def shot(self, name):
        os.makedirs(ARGS.shots, exist_ok=True)
        path = os.path.join(ARGS.shots, f"{name}.png")
        self.browser.save_screenshot(path)
        print(f"screenshot: {path}", flush=True)
        return path

    def running_with_points(self, rig, run, points=2):
        rig.wait_for_state(run, {"running"}, 30)
        self.wait(f"{points} points on the page", lambda: self.stats()["plotted"] >= points)

    # ------------------------------------------------------------ tests
    def test_1_page_loads_clean_under_a_strict_policy(self):
        rig = self.rig(time_scale=200)
        run = rig.submit(read(PLAN_TWO), "two-incidences.toml")
        rig.wait_for_state(run, {"completed"}, 60)
        status, fit = rig.post(f"/v1/runs/{run}/fits", {"models": ["ggx", "beckmann"]})
        self.assertEqual(status, 201, fit)
        self.console()  # drain
        started = time.monotonic()
        self.open_page(rig, run=run)
        self.wait("every sample and the fit on the plot",
                  lambda: self.stats()["plotted"] == 23 and self.stats()["fitLines"] == 2)
        print(f"page load to a full plot with its fit: {time.monotonic() - started:.2f} s", flush=True)
        # Hovering the plot: dygraphs' highlight runs too (its legend plugin would write style
        # attributes the policy refuses; the page draws its own hover line instead).
        from selenium.webdriver.common.action_chains import ActionChains
        ActionChains(self.browser).move_to_element(self.find("plot")).perform()
        self.wait("the hover line", lambda: "theta_o" in self.text("plot-hover"))
        entries = self.console()
        self.assertEqual(self.errors(entries), [], "console errors (CSP violations count)")
        self.assertFalse([e for e in entries if "Content Security Policy" in e["message"]], entries)
        # The page's files: their types, no-cache with an ETag (a 304 when unchanged), the policy.
        types = {"/": "text/html", "/web/app.js": "text/javascript", "/web/plot.js": "text/javascript",
                 "/web/style.css": "text/css", "/web/vendor/dygraph.min.js": "text/javascript",
                 "/web/vendor/dygraph.min.css": "text/css", "/web/favicon.svg": "image/svg+xml"}
        for path, kind in types.items():
            status, body, head = rig.get(path, raw=True)
            self.assertEqual(status, 200, path)
            self.assertTrue(head["Content-Type"].startswith(kind), (path, head["Content-Type"]))
            self.assertEqual(head["Cache-Control"], "no-cache", path)
            csp = head["Content-Security-Policy"]
            for part in ("default-src 'self'", "script-src 'self'", "style-src 'self'", "frame-ancestors 'none'"):
                self.assertIn(part, csp, path)
            self.assertNotIn("unsafe", csp)
            self.assertEqual(head["X-Content-Type-Options"], "nosniff", path)
            self.assertTrue(body, path)
        import urllib.request
        etag = rig.get("/", raw=True)[2]["ETag"]
        req = urllib.request.Request(rig.url + "/", headers={"If-None-Match": etag})
        try:
            urllib.request.urlopen(req, timeout=10)
            self.fail("an unchanged page was sent again")
        except urllib.error.HTTPError as e:
            self.assertEqual(e.code, 304)
        status, _, head = rig.get("/v1/status", raw=True)
        self.assertEqual(head["Cache-Control"], "no-store")
        self.assertEqual(head["X-Content-Type-Options"], "nosniff")

    def test_2_a_sweep_fills_the_plot_point_by_point(self):
        rig = self.rig(time_scale=8)
        self.open_page(rig, token=rig.token)
        # A plan the rig refuses: goniod's message, with its file:line:column, and nothing to queue.
        bad = os.path.join(rig.dir, "bad-plan.toml")
        with open(bad, "w") as f:
            f.write("[plan]\nname = 3\n")
        self.find("plan-file").send_keys(bad)
        self.find("plan-check").click()
        refusal = self.wait("the plan's refusal", lambda: "refused" in self.text("plan-result") and self.text("plan-result"))
        self.assertRegex(refusal, r"bad-plan\.toml:2:\d+: ")
        self.assertFalse(self.find("plan-queue").is_enabled())
        # The plan goes through the page: its check and estimate first, then it is queued.
        self.find("plan-file").send_keys(PLAN_TWO)
        self.find("plan-check").click()
        estimate = self.wait("the plan's check", lambda: self.text("plan-estimate"))
        self.assertIn("23 points", estimate)
        self.assertRegex(estimate, r"estimated rig time \d")
        self.assertEqual(rig.get("/v1/runs")[1]["runs"], [], "a checked plan was queued")
        self.find("plan-queue").click()
        self.wait("run 1 to open", lambda: self.text("run-title").startswith("run 1:"))
        run = 1
        # While it runs: what the page plots never runs ahead of the store, and grows with it.
        seen = []
        deadline = time.monotonic() + 60 * harness.slowdown()
        while True:
            stats = self.stats()
            stored = len(rig.samples(run))
            self.assertLessEqual(stats["plotted"], stored, "the page plotted a point that is not stored")
            if not seen or seen[-1] != stats["plotted"]:
                seen.append(stats["plotted"])
            if rig.get(f"/v1/runs/{run}")[1]["state"] == "completed":
                break
            self.assertLess(time.monotonic(), deadline, "the sweep did not complete")
            time.sleep(0.03)
        self.wait("the last point", lambda: self.stats()["plotted"] == len(rig.samples(run)))
        self.assertEqual(len(rig.samples(run)), 23)
        self.assertEqual(seen, sorted(seen), f"the count went down: {seen}")
        between = [n for n in seen if 0 < n < 23]
        self.assertGreaterEqual(len(between), 3, f"too few steps seen while it ran: {seen}")
        print(f"plotted counts seen during the sweep: {seen}", flush=True)
        self.wait("the progress to say done", lambda: "23 of 23 points" in self.text("progress-text"))
        self.assertIn("23 of 23 points stored", self.text("run-summary"))
        self.assertIn("range", self.text("live-detector"))
        self.assertRegex(self.text("live-axes"), r"sample -?\d+\.\d{3} deg")
        # A fit from the page: its table and its curve on the plot; normal incidence unless chosen.
        self.assertEqual(self.js("return document.getElementById('fit-incidence').selectedOptions[0].textContent"), "0 deg")
        self.assertIn("30 deg", self.text("fit-incidence"))  # as the plan wrote it, not 29.999999999999996
        self.find("fit-start").click()
        self.wait("the fit's table", lambda: self.js("return document.querySelectorAll('#fit-table tbody tr').length") == 3)
        table = self.text("fit-table")
        for model in ("ggx", "beckmann", "phong"):
            self.assertIn(model, table)
        self.assertRegex(table, r"\* ggx")  # gonio-sim's surface is GGX
        self.assertIn("describes the data", self.text("fit-goodness"))
        self.wait("the fit's curves", lambda: self.stats()["fitLines"] == 2)
        # Downloads: each link answers with its file.
        links = self.js("return [...document.querySelectorAll('#downloads a')].map(a => a.getAttribute('href'))")
        self.assertEqual(len(links), 1 + 1 + 2 + 2, links)  # csv, zemax, pab-opto 0 and 30, plot svg and png
        for href in links:
            status, body, head = rig.get(href, raw=True)
            self.assertEqual(status, 200, (href, body[:200]))
            self.assertIn("filename=", head.get("Content-Disposition", ""), href)
        csv = rig.get(f"/v1/runs/{run}/export?format=csv", raw=True)[1].decode()
        self.assertEqual(len([l for l in csv.splitlines() if l and not l.startswith("#")]), 1 + 23)
        # The refused plan's 422 is the one console error (the browser logs every failed request).
        self.assertEqual([e for e in self.errors(self.console()) if "status of 422" not in e["message"]], [])
        self.js("window.scrollTo(0, 0)")
        self.shot("web-1280x800")
        self.js("document.getElementById('fit-table').scrollIntoView()")  # below the fold: fit, downloads, events
        self.shot("web-1280x800-fit")
        self.js("window.scrollTo(0, 0)")
        self.viewport(820, 1180)
        self.wait("the plot at tablet width", lambda: self.stats()["plotted"] == 23)
        self.shot("web-820x1180")

    def test_3_pause_and_resume_change_the_run_state(self):
        rig = self.rig(time_scale=4)
        run = rig.submit(read(PLAN_LONG), "long.toml")
        self.open_page(rig, token=rig.token, run=run)
        self.running_with_points(rig, run)
        # The run's head and progress follow the point events, not only its state changes.
        self.wait("the head to count the plotted points", lambda: (lambda m: m and int(m.group(1)) >= 2)(
            re.search(r"(\d+) of 41 points stored", self.text("run-summary"))))
        self.wait("the progress to count them", lambda: (lambda m: m and int(m.group(1)) >= 2)(
            re.search(r"^(\d+) of 41 points; rig time", self.text("progress-text"))))
        self.wait("pause to be offered", lambda: self.find("pause").is_enabled())
        self.find("pause").click()
        rig.wait_for_state(run, {"paused"}, 20)
        self.wait("the page to show paused", lambda: self.text("run-summary").startswith("paused"))
        self.wait("the pause's answer", lambda: "pause accepted" in self.text("command-result"))
        self.assertFalse(self.find("pause").is_enabled())
        self.wait("resume to be offered", lambda: self.find("resume").is_enabled())
        self.find("resume").click()
        rig.wait_for_state(run, {"running"}, 20)
        self.wait("the page to show running", lambda: self.text("run-summary").startswith("running"))
        # Abort takes a second click (it ends the run).
        self.find("abort").click()
        self.assertEqual(self.find("abort").text, "Confirm abort")
        self.assertEqual(rig.get(f"/v1/runs/{run}")[1]["state"], "running")
        self.find("abort").click()
        rig.wait_for_state(run, {"aborted"}, 20)
        self.wait("the page to show aborted", lambda: self.text("run-summary").startswith("aborted"))
        self.wait("the pause, resume and abort in the event log",
                  lambda: all(word in self.text("events") for word in ("paused", "resume", "aborted")))
        self.assertEqual(self.errors(self.console()), [])

    def test_4_the_stop_button_stops_every_axis(self):
        rig = self.rig(time_scale=4)
        run = rig.submit(read(PLAN_LONG), "long.toml")
        self.open_page(rig, token=rig.token, run=run)
        self.running_with_points(rig, run)
        # A second page in the same browser shares the first one's event stream (a browser opens
        # only 6 connections to one address): it shows the stop from the events the first passes on.
        first = self.browser.current_window_handle
        self.browser.switch_to.new_window("window")
        second = self.browser.current_window_handle
        self.browser.get(rig.url + "/")
        self.wait("the second page to read the rig", lambda: "single-interface" in self.text("rig-name"))
        self.wait("the second page to share the stream", lambda: self.js("return window.gonio.stream") == "shared")
        self.assertIn("read-only", self.text("token-state"))  # the token is kept for its own tab only
        self.browser.switch_to.window(first)
        self.assertEqual(self.js("return window.gonio.stream"), "own")
        axes = rig.axes()
        self.find("estop").click()  # one click, no confirmation
        stops = self.wait("an estop row for every axis in gonio-sim's log",
                          lambda: (lambda rows: rows if {r["axis"] for r in rows if r["kind"] == "estop"} >= set(axes) else None)(rig.commands()))
        first_stop = min(r["rig_time"] for r in stops if r["kind"] == "estop")
        # Then nothing moves: no move or home command while the rig clock runs on for 4 rig seconds.
        rig.wait_for("4 rig seconds after the stop", lambda: rig.sim_rig_time() > first_stop + 4, 10)
        after = [r for r in rig.commands() if r["rig_time"] > first_stop and r["kind"] in ("move", "home")]
        self.assertEqual(after, [], "commands after the emergency stop")
        banner = self.wait("the stop's answer", lambda: "every axis confirmed" in self.text("estop-result") and self.text("estop-result"))
        for axis in axes:
            self.assertIn(f"{axis}: stopped", banner)
        rig.wait_for_state(run, {"paused"}, 10)
        self.wait("the header to say so", lambda: self.text("daemon-state") == "EMERGENCY STOP")
        self.wait("the stop in the event log", lambda: "emergency stop" in self.text("events"))
        self.js("window.scrollTo(0, 0)")
        self.shot("web-estop-1280x800")
        self.assertEqual(self.errors(self.console()), [])
        self.browser.switch_to.window(second)
        self.wait("the stop on the second page", lambda: "every axis confirmed" in self.text("estop-result"))
        self.wait("its header to say so", lambda: self.text("daemon-state") == "EMERGENCY STOP")
        self.assertEqual(self.errors(self.console()), [])
        self.browser.close()
        self.browser.switch_to.window(first)
        # A stop no controller confirms (gonio-sim gone, as a rig without power) is shown as the
        # API answers it: each axis NOT confirmed, with what to do by hand.
        rig.sim.stop(signal.SIGKILL)
        self.find("estop").click()
        banner = self.wait("the unconfirmed stop", lambda: "NOT confirmed" in self.text("estop-result")
                           and self.text("estop-result"))
        for axis in axes:
            self.assertIn(f"{axis}: NOT confirmed - stop {axis} by hand", banner)
        self.assertRegex(banner, r"^Emergency stop NOT confirmed: stop (sample, detector|detector, sample) by hand")
        self.assertIn("link is down", banner)  # goniod's reason, under each axis
        self.assertIn("bad", self.find("estop-result").get_attribute("class"))
        self.js("window.scrollTo(0, 0)")
        self.shot("web-estop-unconfirmed-1280x800")

    def test_5_a_read_only_page_refuses_controls(self):
        rig = self.rig(time_scale=4)
        run = rig.submit(read(PLAN_LONG), "long.toml")
        self.open_page(rig, run=run)  # no token
        self.running_with_points(rig, run)
        for button in ("pause", "resume", "abort", "fit-start", "plan-check", "plan-queue"):
            element = self.find(button)
            self.assertFalse(element.is_enabled(), button)
            self.assertIn("read-only", element.get_attribute("title"), button)
        self.assertIn("read-only", self.text("controls-reason"))
        self.find("pause").click()  # a disabled button: nothing is sent
        # The stop stays in sight; on this rig (estop_needs_token = true, the default) it says why it is off.
        stop = self.find("estop")
        self.assertTrue(stop.is_displayed())
        self.assertFalse(stop.is_enabled())
        self.assertIn("needs the token", self.text("estop-reason"))
        points = len(rig.samples(run))
        self.wait("more points while nothing was paused", lambda: len(rig.samples(run)) > points + 2)
        self.assertEqual(rig.get(f"/v1/runs/{run}")[1]["state"], "running")
        # A wrong token is refused by goniod, and the page says so and drops it.
        self.find("token-input").send_keys("not-the-token-0123456789")
        self.find("token-use").click()
        self.wait("pause to be offered", lambda: self.find("pause").is_enabled())
        self.find("pause").click()
        self.wait("the refusal", lambda: "refused the token" in self.text("token-state"))
        self.assertIn("refused", self.text("command-result"))
        self.assertFalse(self.find("pause").is_enabled())
        self.assertEqual(rig.get(f"/v1/runs/{run}")[1]["state"], "running")
        # The refused request is the one console error (the browser logs every 401).
        self.assertEqual([e for e in self.errors(self.console()) if "401" not in e["message"]], [])

        # A lab that set [api] estop_needs_token = false: the stop works without the token.
        open_rig = self.rig(time_scale=4, api_table='listen = "127.0.0.1:8750"\ntoken_file = "goniod.token"\n'
                                                     'estop_needs_token = false')
        self.assertFalse(open_rig.get("/v1/rig")[1]["api"]["estop_needs_token"])
        # The page is open before the run exists: it follows the run that starts.
        self.open_page(open_rig)
        self.assertEqual(self.text("run-title"), "")
        run = open_rig.submit(read(PLAN_LONG), "long.toml")
        self.wait(f"the page to follow run {run}", lambda: self.text("run-title").startswith(f"run {run}:"))
        self.running_with_points(open_rig, run)
        self.assertFalse(self.find("pause").is_enabled())
        self.assertTrue(self.find("estop").is_enabled())
        self.find("estop").click()
        axes = open_rig.axes()
        self.wait("an estop row for every axis", lambda: {r["axis"] for r in open_rig.commands() if r["kind"] == "estop"} >= set(axes))
        self.wait("the stop's answer", lambda: "every axis confirmed" in self.text("estop-result"))
        open_rig.wait_for_state(run, {"paused"}, 10)
        self.assertEqual(self.errors(self.console()), [])

    def test_6_a_goniod_restart_is_survived(self):
        rig = self.rig(time_scale=10)
        run = rig.submit(read(PLAN_LONG), "long.toml")
        self.open_page(rig, token=rig.token, run=run)
        self.running_with_points(rig, run, 3)
        rig.kill_goniod()  # as a crash leaves it
        self.wait("the page to say goniod cannot be reached", lambda: "cannot be reached" in self.text("connection")
                  and self.find("connection").is_displayed())
        at_crash = self.stats()["plotted"]
        self.js("window.scrollTo(0, 0)")
        self.shot("web-unreachable-1280x800")
        self.assertEqual(self.text("daemon-state"), "unreachable")
        self.assertFalse(self.find("pause").is_enabled())
        self.assertIn("cannot be reached", self.find("pause").get_attribute("title"))
        rig.restart_goniod()
        self.wait("the page to be back", lambda: "goniod is back" in self.text("connection") or not self.find("connection").is_displayed())
        resume = self.wait("the crash resume on the page", lambda: self.find("run-resume").is_displayed() and self.text("run-resume"))
        self.assertIn("resumed this run at point", resume)
        self.assertIn("crash", resume)
        self.shot("web-resumed-1280x800")
        rig.wait_for_state(run, {"completed"}, 60)
        self.wait("every sample on the plot", lambda: self.stats()["plotted"] == len(rig.samples(run)) == 41)
        self.assertGreater(41, at_crash)
        self.assertEqual(self.errors(self.console(), allow_network=True), [])
        self.assertTrue(self.find("pause").get_attribute("title") in ("", None))


def main():
    global ARGS
    parser = argparse.ArgumentParser()
    parser.add_argument("--goniod", required=True)
    parser.add_argument("--gonio-sim", required=True)
    parser.add_argument("--source-dir", required=True)
    parser.add_argument("--shots", required=True, help="folder for the screenshots")
    ARGS, rest = parser.parse_known_args()
    started = time.monotonic()
    program = unittest.main(argv=[sys.argv[0]] + rest, exit=False, verbosity=2)
    result = program.result
    failed = len(result.failures) + len(result.errors)
    print(f"{result.testsRun - failed} passed, {failed} failed ({time.monotonic() - started:.1f} s)")
    sys.exit(0 if result.wasSuccessful() else 1)


if __name__ == "__main__":
    main()
