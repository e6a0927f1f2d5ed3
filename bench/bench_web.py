"""The web page's performance row (issue 14; docs/performance.md): with PAGES pages open in Debian's
headless chromium during a sweep against gonio-sim,
  - page load: from the browser's navigation start to the page having read the rig, the status
    and the runs (the first paint of the runs table), per page;
  - commit to plot: from a point's event time (goniod writes it in the sample's own transaction,
    GET /v1/runs/{id}/events `at`, ms) to the moment the page drew that point (window.gonio
    .plottedAt, ms, the same machine's clock), over every point and page;
  - goniod's overhead per point: its CPU time (utime + stime, /proc) from the run's start to its end
    divided by the points, with those pages open against the same sweep with none, on fresh rigs.
Run by scripts/perf.sh; by hand:
  python3 bench/bench_web.py --goniod build/daemon/goniod/goniod --gonio-sim build/simulators/gonio-sim
      [--pages 8] [--time-scale 20] [--quick]
Every wait is on a condition (the API, the page's DOM), never a fixed sleep."""

import argparse
import datetime
import os
import shutil
import statistics
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SOURCE = os.path.dirname(HERE)
sys.path.insert(0, os.path.join(SOURCE, "tests", "web"))
import harness  # noqa: E402

PLAN = """
[plan]
name = "bench-web"
description = "bench_web: theta_i 0, transmission, -40..40 by {step} deg"
[sweep]
incidences = [0.0]
sides = ["transmission"]
[[sweep.outgoing]]
side = "transmission"
from = -40.0
to = 40.0
step = {step}
[acquisition]
integration = 0.1
repeats = 1
reference_every = 0
dark_every = 0
drift_limit = 0.05
retries = 3
"""


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def epoch_ms(iso):
    return datetime.datetime.fromisoformat(iso.replace("Z", "+00:00")).timestamp() * 1000.0


def sweep(rig, plan):
    """Submits the plan, returns (points, goniod CPU seconds, wall seconds) from its start to its end."""
    pid = rig.goniod.proc.pid
    before = cpu_seconds(pid)
    started = time.monotonic()
    run = rig.submit(plan, "bench-web.toml")
    rig.wait_for_state(run, {"completed"}, 600)
    cpu = cpu_seconds(pid) - before
    wall = time.monotonic() - started
    return run, len(rig.samples(run)), cpu, wall


def percentile(values, q):
    values = sorted(values)
    return values[min(len(values) - 1, int(round(q * (len(values) - 1))))]


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--goniod", required=True)
    parser.add_argument("--gonio-sim", required=True)
    parser.add_argument("--pages", type=int, default=8)
    parser.add_argument("--time-scale", type=float, default=20.0)
    parser.add_argument("--quick", action="store_true", help="1 deg steps (41 points after the symmetry of normal incidence) instead of 0.5 (81)")
    args = parser.parse_args()
    plan = PLAN.format(step=1.0 if args.quick else 0.5)

    # Without pages.
    bare = harness.Rig(args.goniod, args.gonio_sim, SOURCE, time_scale=args.time_scale)
    try:
        _, n0, cpu0, wall0 = sweep(bare, plan)
    finally:
        bare.close()

    # With PAGES pages, each in its own window of one headless chromium.
    rig = harness.Rig(args.goniod, args.gonio_sim, SOURCE, time_scale=args.time_scale)
    profile = tempfile.mkdtemp(prefix="gonio-bench-chromium-")
    browser = harness.chromium(profile)
    try:
        loads = []
        handles = []
        for k in range(args.pages):
            if k:
                browser.switch_to.new_window("window")
            handles.append(browser.current_window_handle)
            browser.get(rig.url + "/")
            # ms from this page's navigation start to its first runs table (app.js start()).
            loads.append(rig.wait_for("the page to show the runs", lambda: browser.execute_script(
                "return window.gonio && window.gonio.readyAt"), 20))
        run, n1, cpu1, wall1 = sweep(rig, plan)
        events = []
        after = None
        while True:
            status, body = rig.get(f"/v1/runs/{run}/events?limit=10000" + (f"&after={after}" if after else ""))
            events += body["events"]
            if body["next"] is None:
                break
            after = body["next"]
        committed = {e["data"]["point"]: epoch_ms(e["at"]) for e in events if e["kind"] == "point"}
        delays = []
        missing = 0
        for handle in handles:
            browser.switch_to.window(handle)
            rig.wait_for("every point on the page", lambda: browser.execute_script(
                "return window.gonio && window.gonio.samples") == n1, 30)
            plotted = browser.execute_script("return window.gonio.plottedAt")
            for point, at in committed.items():
                if str(point) in plotted:
                    delays.append(plotted[str(point)] - at)
                else:
                    missing += 1
    finally:
        browser.quit()
        shutil.rmtree(profile, ignore_errors=True)
        rig.close()

    print(f"web page, {args.pages} pages open in headless chromium, sweep of {n1} points at time scale "
          f"{args.time_scale:g}")
    print(f"  page load (navigation start to the runs shown): median {statistics.median(loads):.0f} ms, "
          f"max {max(loads):.0f} ms over {len(loads)} pages")
    if delays:
        print(f"  commit to point on the page: median {statistics.median(delays):.0f} ms, "
              f"p95 {percentile(delays, 0.95):.0f} ms, max {max(delays):.0f} ms over {len(delays)} "
              f"(points x pages){'; ' + str(missing) + ' never drawn' if missing else ''}")
    print(f"  goniod CPU per point: {1000 * cpu0 / n0:.2f} ms with no page, {1000 * cpu1 / n1:.2f} ms with "
          f"{args.pages} pages (overhead {1000 * (cpu1 / n1 - cpu0 / n0):+.2f} ms per point)")
    print(f"  wall time per point: {1000 * wall0 / n0:.1f} ms with no page, {1000 * wall1 / n1:.1f} ms with "
          f"{args.pages} pages")
    # goniod polls the axes on the wall clock: a sweep slowed by the browsers sharing the cores
    # costs goniod more CPU per point without any request; its CPU per wall second tells them apart.
    print(f"  goniod CPU per wall second: {100 * cpu0 / wall0:.1f} % with no page, {100 * cpu1 / wall1:.1f} % with "
          f"{args.pages} pages (machine load {open('/proc/loadavg').read().split()[0]} on {os.cpu_count()} cores)")
    return 0 if not missing else 1


if __name__ == "__main__":
    sys.exit(main())
