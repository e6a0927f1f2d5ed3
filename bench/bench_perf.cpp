// The performance report of issue 7 (scripts/perf.sh), one table from one run:
//  - sweep efficiency: the paper's sweep (rigs/single-interface.toml) and a full-hemisphere sweep
//    (rigs/out-of-plane.toml) run by goniod on gonio-sim, real processes; the rig time the run
//    took against the motion lower bound of plan.hpp's estimate() in the planner's order (each
//    move's slowest axis trapezoid with its backlash leg, settle, integration x repeats,
//    references and darks), with a breakdown of the difference;
//  - the planner's order against the naive nested-loop order on the full hemisphere (model time);
//  - daemon overhead per point in wall time: each sweep runs at two time scales; wall time
//    W(s) = R / s + O separates the rig's own time R (rig seconds) from the wall time O the
//    daemon spends outside it (Modbus round trips, reduction, commit, events);
//  - storage: durable samples per second in the engine's commit pattern (Store::commit_sample:
//    the sample and the cursor in one transaction, WAL, synchronous=FULL) on this disk;
//  - analysis: BSDF evaluations and samples per second (bench_analysis), fit time and the ratio
//    to scipy (bench_fit + fit_scipy.py), run as child programs.
// Usage: bench_perf [--quick] [--scales S1,S2] [--db-dir DIR]
#include <sys/wait.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/rig_model.hpp"
#include "gonio/daemon/store.hpp"
#include "store_fixture.hpp"
#include "gonio/protocol/rig.hpp"
#include "rig_harness.hpp"

#ifndef GONIO_SOURCE_DIR
#error "define GONIO_SOURCE_DIR, BENCH_ANALYSIS_BIN and BENCH_FIT_BIN"
#endif

namespace {

namespace gd = gonio::daemon;
namespace gp = gonio::protocol;
namespace gt = gonio::test;
using Clock = std::chrono::steady_clock;
using nlohmann::json;

std::string source(const std::string& relative) { return std::string(GONIO_SOURCE_DIR) + "/" + relative; }

double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

// One row of the table: what, the figure, the aim and its verdict ("" when there is no aim).
struct Row {
  std::string what, figure, aim, verdict;
};
std::vector<Row> rows;

std::string format(const char* fmt, double a, double b = 0, double c = 0, double d = 0) {
  char buffer[256];
  std::snprintf(buffer, sizeof buffer, fmt, a, b, c, d);
  return buffer;
}

void add_row(std::string what, std::string figure, std::string aim = "", std::optional<bool> pass = {}) {
  rows.push_back({std::move(what), std::move(figure), std::move(aim), pass ? (*pass ? "PASS" : "MISS") : ""});
}

struct Sweep {
  std::string label, rig_file, plan_file;
  gp::Rig rig;
  gd::Plan plan;
  gd::ExpandedPlan expanded;
  int measured = 0;  // points that are not masked
};

Sweep load_sweep(const std::string& label, const std::string& rig_file, const std::string& plan_file) {
  Sweep s;
  s.label = label;
  s.rig_file = source(rig_file);
  s.plan_file = source(plan_file);
  s.rig = gp::load_rig(s.rig_file);
  s.plan = gd::load_plan(s.plan_file, s.rig);
  s.expanded = gd::expand_plan(s.plan, s.rig);
  for (const auto& p : s.expanded.points) s.measured += p.masked ? 0 : 1;
  return s;
}

// One run of a sweep on gonio-sim through goniod.
struct Measured {
  bool ok = false;
  std::string failure;
  double time_scale = 0;
  double client_wall = 0;   // seconds from submission until the harness saw the completed state
  double rig_time = 0;      // goniod's rig time of the run (its completed event)
  double wall() const { return rig_time / time_scale; }  // goniod's rig clock is wall x scale
  double homing = 0;        // rig seconds from the run's start to the first reference event
  double per_point_excess = 0;  // rig seconds per measured point beyond the model's move+settle+integration
  double references = 0;    // rig seconds spent on re-measured references (after the first)
  int range_steps = 0;      // detector range changes between consecutive stored points
  int points = 0;
};

double iso_seconds(const std::string& at) {  // "2026-12-13T04:59:46.766Z" -> seconds within the day
  if (at.size() < 23) return 0;
  return std::stod(at.substr(11, 2)) * 3600 + std::stod(at.substr(14, 2)) * 60 + std::stod(at.substr(17, 6));
}

Measured run_on_sim(const Sweep& sweep, double time_scale) {
  Measured m;
  m.time_scale = time_scale;
  try {
    gt::RigOptions options;
    options.time_scale = time_scale;
    options.base_rig = sweep.rig_file;
    gt::SimulatedRig rig(options);
    const auto t0 = Clock::now();
    auto [status, body] = rig.post("/v1/runs", {{"plan_toml", gt::read_text_file(sweep.plan_file)},
                                               {"plan_name", std::filesystem::path(sweep.plan_file).filename().string()}});
    if (status != 201) throw std::runtime_error("submission refused: " + body.dump());
    const std::int64_t run = body.at("id").get<std::int64_t>();
    const double budget = 60.0 + 4.0 * sweep.expanded.estimate.total() / time_scale;
    const json done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, budget);
    m.client_wall = seconds_since(t0);
    if (done.at("state") != "completed") throw std::runtime_error("run ended " + done.dump());
    auto [estatus, events] = rig.get("/v1/runs/" + std::to_string(run) + "/events");
    if (estatus != 200) throw std::runtime_error("events: " + events.dump());
    // Breakdown from the events: goniod's rig time at each stored point, wall stamps otherwise.
    double running_at = 0, first_reference_at = -1;
    std::vector<double> point_rig_time;  // by point index, -1 if no event
    point_rig_time.assign(sweep.expanded.points.size(), -1);
    std::vector<double> reference_at;
    for (const auto& e : events.at("events")) {
      const std::string kind = e.at("kind");
      const double at = iso_seconds(e.at("at"));
      if (kind == "state" && e.at("message") == "running") running_at = at;
      if (kind == "reference") {
        if (first_reference_at < 0) first_reference_at = at;
        reference_at.push_back(at);
      }
      if (kind == "point") {
        const auto idx = e.at("data").at("point").get<std::size_t>();
        if (idx < point_rig_time.size()) point_rig_time[idx] = e.at("data").at("rig_time").get<double>();
      }
      if (kind == "state" && e.at("message") == "completed") m.rig_time = e.at("data").at("rig_time").get<double>();
    }
    m.homing = first_reference_at >= 0 ? (first_reference_at - running_at) * time_scale : 0;
    // Per measured point: the interval between consecutive stored points against the model's
    // move + settle + integration x repeats for that move.
    double settle = 0;
    for (const auto& a : sweep.rig.axes) settle = std::max(settle, a.settle);
    gonio::analysis::AxisAngles at{};
    double previous = -1, excess = 0;
    int counted = 0, since_reference = 0;
    for (std::size_t k = 0; k < sweep.expanded.points.size(); ++k) {
      const auto& p = sweep.expanded.points[k];
      if (p.masked) continue;
      const double model = gd::move_time(sweep.rig, at, p.axes) + settle + sweep.plan.integration * sweep.plan.repeats;
      at = p.axes;
      const bool reference_here = sweep.plan.reference_every > 0 && since_reference >= sweep.plan.reference_every;
      since_reference = reference_here ? 1 : since_reference + 1;
      if (point_rig_time[k] < 0) continue;
      if (previous >= 0) {
        const double interval = point_rig_time[k] - previous;
        if (reference_here) {
          m.references += interval - model;  // this interval also re-measured the references
        } else {
          excess += interval - model;
          ++counted;
        }
      }
      previous = point_rig_time[k];
    }
    m.per_point_excess = counted > 0 ? excess / counted : 0;
    // Auto-range steps: each restarts the reading (one integration lost) and waits the range settle.
    auto [sstatus, stored] = rig.get("/v1/runs/" + std::to_string(run) + "/samples");
    if (sstatus == 200) {
      std::map<std::int64_t, int> range_by_point;
      for (const auto& x : stored.at("samples"))
        if (!x.at("masked").get<bool>()) range_by_point[x.at("point").get<std::int64_t>()] = x.at("range").get<int>();
      int last = -1;
      for (const auto& [point, range] : range_by_point) {
        if (last >= 0) m.range_steps += std::abs(range - last);
        last = range;
      }
    }
    m.points = static_cast<int>(sweep.expanded.points.size());
    rig.stop();
    m.ok = m.rig_time > 0;
    if (!m.ok) m.failure = "no completed event with a rig time";
  } catch (const std::exception& e) {
    m.failure = e.what();
  }
  return m;
}

// Durable samples per second: a run of `points` planned points committed one by one, each with
// its cursor (the engine's pattern), into a fresh database in `dir`.
double storage_rate(const std::string& dir, double budget_seconds, int& committed) {
  const std::string path = dir + "/bench_perf_store.db";
  std::filesystem::remove(path);
  std::filesystem::remove(path + "-wal");
  std::filesystem::remove(path + "-shm");
  double rate = 0;
  {
    gd::Store store(path);
    constexpr int kPoints = 20000;
    const std::int64_t id = gonio::bench::start_bench_run(store, kPoints);
    gd::SampleRecord s;
    s.run_id = id;
    s.readback_json = R"({"detector":180.001,"sample":-0.001})";
    const auto t0 = Clock::now();
    committed = 0;
    while (committed < kPoints && (committed < 50 || seconds_since(t0) < budget_seconds)) {
      s.point_index = committed;
      s.rig_time = committed;
      s.raw_signal = 1e-6 + committed * 1e-12;
      s.bsdf = 0.3;
      s.bsdf_sigma = 0.001;
      store.commit_sample(s, committed + 1);
      ++committed;
    }
    rate = committed / seconds_since(t0);
  }
  std::filesystem::remove(path);
  std::filesystem::remove(path + "-wal");
  std::filesystem::remove(path + "-shm");
  return rate;
}

// Runs a program and returns its standard output (empty and a message on failure).
std::string run_program(const std::string& command, bool& ok) {
  std::string out;
  std::FILE* pipe = popen(command.c_str(), "r");
  ok = pipe != nullptr;
  if (!pipe) return out;
  char buffer[4096];
  size_t n;
  while ((n = std::fread(buffer, 1, sizeof buffer, pipe)) > 0) out.append(buffer, n);
  const int status = pclose(pipe);
  ok = status != -1 && WIFEXITED(status) && WEXITSTATUS(status) == 0;
  return out;
}

std::vector<std::string> lines_of(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream s(text);
  std::string line;
  while (std::getline(s, line)) out.push_back(line);
  return out;
}

std::vector<std::string> words_of(const std::string& line) {
  std::vector<std::string> out;
  std::stringstream s(line);
  std::string w;
  while (s >> w) out.push_back(w);
  return out;
}

// bench_analysis's tables (a) and (b): evaluations per second per model, samples per second per
// sampling method (the best and the worst over its cases).
void analysis_rows() {
  bool ok = false;
  const std::string out = run_program(std::string(BENCH_ANALYSIS_BIN) + " 2>&1", ok);
  if (!ok) {
    add_row("analysis: BSDF evaluations/s", "n/a (" + std::string(BENCH_ANALYSIS_BIN) + " failed)");
    return;
  }
  int section = 0;
  std::map<std::string, std::pair<double, double>> samplers;  // model + method -> min, max samples/s
  auto number = [](const std::string& w, double& value) {
    char* end = nullptr;
    value = std::strtod(w.c_str(), &end);
    return end && *end == '\0' && end != w.c_str();
  };
  for (const std::string& line : lines_of(out)) {
    if (line.rfind("(a)", 0) == 0) section = 1;
    else if (line.rfind("(b)", 0) == 0) section = 2;
    else if (line.rfind("(c)", 0) == 0) section = 3;
    const auto w = words_of(line);
    double rate = 0, theta = 0;
    // (a) data lines: "model parameters... evals/s ns/eval" (printf "%-10s %-42s %14.3e %10.1f").
    if (section == 1 && w.size() >= 4 && line.size() > 53 && number(w[w.size() - 2], rate)) {
      std::string label = line.substr(0, 53);
      label.erase(label.find_last_not_of(' ') + 1);
      for (std::size_t k = 1; k < label.size(); ++k)  // one space between model and parameters
        if (label[k] == ' ' && label[k - 1] == ' ') label.erase(k--, 1);
      add_row("analysis: BSDF evaluations/s, " + label,
              format("%.3g evals/s (%.1f ns each)", rate, std::strtod(w.back().c_str(), nullptr)));
    }
    // (b) data lines: model, theta, method, mean, variance, max weight, samples/s, efficiency, failed.
    if (section == 2 && w.size() >= 9 && number(w[1], theta) && number(w[6], rate)) {
      auto [it, fresh] = samplers.try_emplace(w[0] + " " + w[2], rate, rate);
      if (!fresh) it->second = {std::min(it->second.first, rate), std::max(it->second.second, rate)};
    }
  }
  for (const auto& [method, range] : samplers)
    add_row("analysis: samples/s, " + method, format("%.3g .. %.3g samples/s (theta_i 0, 60, 80)", range.first, range.second));
}

void fit_rows() {
  bool ok = false;
  const std::string csv = std::filesystem::temp_directory_path().string() + "/bench_perf_fit.csv";
  const std::string command = std::string(BENCH_FIT_BIN) + " " + csv + " 5 2>&1";
  const std::string out = run_program(command, ok);
  std::filesystem::remove(csv);
  std::optional<double> ceres_ms, scipy_ms, ratio, ceres_cpu, scipy_cpu, cpu_ratio;
  for (const std::string& line : lines_of(out)) {
    double a, b, c;
    if (std::sscanf(line.c_str(), "three-model fit, wall: ceres %lf ms (median of %*d, one thread), scipy %lf ms; ratio scipy/ceres %lfx", &a, &b, &c) == 3) {
      ceres_ms = a;
      scipy_ms = b;
      ratio = c;
    }
    if (std::sscanf(line.c_str(), "three-model fit, process CPU: ceres %lf ms, scipy %lf ms; ratio scipy/ceres %lfx", &a, &b, &c) == 3) {
      ceres_cpu = a;
      scipy_cpu = b;
      cpu_ratio = c;
    }
  }
  if (!ok || !ratio) {
    add_row("analysis: fit time (3 models, 1000 samples)", "n/a: " + command);
    add_row("analysis: fit ratio scipy/ceres", "n/a: " + command);
    return;
  }
  add_row("analysis: fit time (3 models, 1000 samples, wall)", format("ceres %.1f ms, scipy %.1f ms", *ceres_ms, *scipy_ms));
  add_row("analysis: fit ratio scipy/ceres (wall)", format("%.1fx", *ratio));
  if (cpu_ratio)
    add_row("analysis: fit ratio scipy/ceres (process CPU)",
            format("%.1fx (ceres %.1f ms, scipy %.1f ms)", *cpu_ratio, *ceres_cpu, *scipy_cpu));
}

}  // namespace

int main(int argc, char** argv) {
  bool quick = false;
  double scales[2] = {25, 100};
  std::string db_dir = std::filesystem::current_path().string();
  for (int k = 1; k < argc; ++k) {
    const std::string a = argv[k];
    if (a == "--quick") {
      quick = true;
    } else if (a == "--scales" && k + 1 < argc) {
      if (std::sscanf(argv[++k], "%lf,%lf", &scales[0], &scales[1]) != 2 || !(scales[0] > 0) ||
          !(scales[1] > scales[0])) {
        std::fprintf(stderr, "bench_perf: --scales wants two increasing time scales, e.g. 25,100\n");
        return 2;
      }
    } else if (a == "--db-dir" && k + 1 < argc) {
      db_dir = argv[++k];
    } else {
      std::fprintf(stderr, "usage: bench_perf [--quick] [--scales S1,S2] [--db-dir DIR]\n"
                           "  --quick: the model rows and storage only (no gonio-sim runs, no analysis)\n");
      return 2;
    }
  }
  const auto start = Clock::now();
  try {
    const Sweep paper = load_sweep("paper", "rigs/single-interface.toml", "plans/paper.toml");
    const Sweep hemisphere = load_sweep("full hemisphere", "rigs/out-of-plane.toml", "plans/full-hemisphere.toml");

    // ---- Planner order against the nested-loop order (model time) ----
    for (const Sweep* s : {&paper, &hemisphere}) {
      const auto nested = gd::estimate(s->plan, s->rig, gd::nested_loop_order(s->expanded.points));
      const auto& planner = s->expanded.estimate;
      const double ratio = nested.total() / planner.total();
      const bool aimed = s == &hemisphere;
      add_row("planner vs nested-loop order, " + s->label + " (" + std::to_string(s->measured) + " points)",
              format("%.0f s vs %.0f s model time: %.2fx faster", planner.total(), nested.total(), ratio) +
                  format(" (motion alone %.0f s vs %.0f s)", planner.motion, nested.motion),
              aimed ? ">= 1.30x" : "", aimed ? std::optional<bool>(ratio >= 1.3) : std::nullopt);
    }

    // ---- Sweeps on gonio-sim ----
    if (!quick) {
      for (const Sweep* s : {&paper, &hemisphere}) {
        // The motion lower bound: moves, settles, integration and references (no poll lag).
        const auto& e = s->expanded.estimate;
        const double bound = e.motion + e.settle + e.integration + e.references;
        Measured m[2];
        for (int k = 0; k < 2; ++k) {
          std::fprintf(stderr, "bench_perf: %s sweep on gonio-sim at time scale %g ...\n", s->label.c_str(), scales[k]);
          m[k] = run_on_sim(*s, scales[k]);
          if (!m[k].ok) std::fprintf(stderr, "bench_perf: %s at scale %g: %s\n", s->label.c_str(), scales[k], m[k].failure.c_str());
        }
        const std::string name = s->label + " (" + std::to_string(s->measured) + " points)";
        for (const Measured& r : m) {
          const std::string at = format(" at x%g", r.time_scale);
          if (!r.ok) {
            add_row("sweep efficiency, " + name + at, "n/a: " + r.failure, "<= 1.05", false);
            continue;
          }
          // At xS goniod's wall time counts S times in its rig clock: no real rig runs like that,
          // so the aim is judged on the x1 row below, which takes it out.
          const double ratio = r.rig_time / bound;
          add_row("sweep efficiency, " + name + at,
                  format("rig time %.1f s / lower bound %.1f s = %.3f", r.rig_time, bound, ratio) +
                      format(" (daemon wall time counted x%g)", r.time_scale),
                  "see x1");
          add_row("  where the rest went (rig s)" + at,
                  format("start (connect, home, first references) %.1f, later references %.1f, ", r.homing,
                         r.references) +
                      format("%.3f per point beyond move+settle+integration (x %.0f points = %.1f)", r.per_point_excess,
                             s->measured, r.per_point_excess * s->measured) +
                      format(", of which >= %.0f auto-range steps x (integration + range settle) = %.1f",
                             r.range_steps, r.range_steps * (s->plan.integration + s->rig.detector.range_settle)));
          const double outside = (r.wall() - bound / r.time_scale) / s->measured;
          add_row("  wall beyond the bound per point" + at,
                  format("%.2f ms ((run wall %.2f s - bound/scale %.2f s) / points)", 1e3 * outside, r.wall(),
                         bound / r.time_scale));
        }
        if (m[0].ok && m[1].ok) {
          // T(s) = R + s O: goniod's rig time at scale s is the rig's own time R plus the daemon's
          // wall time O stretched by the scale. Two scales give both; T(1) = R + O is what a real
          // rig (scale 1) would take.
          const double s0 = m[0].time_scale, s1 = m[1].time_scale;
          const double overhead = (m[1].rig_time - m[0].rig_time) / (s1 - s0);
          const double rig_own = m[0].rig_time - s0 * overhead;
          const double real_time = rig_own + overhead;
          const double per_point = overhead / s->measured;
          add_row("sweep efficiency, " + name + " at x1 (from both scales)",
                  format("rig time %.1f s / lower bound %.1f s = %.3f", real_time, bound, real_time / bound), "<= 1.05",
                  real_time / bound <= 1.05);
          // Below the bound is impossible: the two runs saw different overheads (the load changed).
          if (real_time < 0.98 * bound) rows.back().verdict = "NOISY (below the bound: rerun, or lower scales)";
          add_row("daemon overhead per point, " + name,
                  format("%.2f ms wall (daemon %.2f s per run outside the rig's own %.1f s", 1e3 * per_point, overhead,
                         rig_own) +
                      format("; x%g and x%g)", s0, s1),
                  "< 2 ms", per_point < 2e-3);
        }
      }
    }

    // ---- Storage ----
    int committed = 0;
    const double rate = storage_rate(db_dir, quick ? 2.0 : 5.0, committed);
    add_row("storage: durable samples/s (commit_sample + cursor, WAL, synchronous=FULL)",
            format("%.0f samples/s (%.2f ms each, ", rate, 1e3 / rate) + std::to_string(committed) +
                " commits in " + db_dir + ")");

    // ---- Analysis ----
    if (!quick) {
      analysis_rows();
      fit_rows();
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_perf: %s\n", e.what());
    return 1;
  }

  std::size_t w0 = 4, w1 = 6, w2 = 3;
  for (const Row& r : rows) {
    w0 = std::max(w0, r.what.size());
    w1 = std::max(w1, r.figure.size());
    w2 = std::max(w2, r.aim.size());
  }
  std::printf("%-*s | %-*s | %-*s | %s\n", static_cast<int>(w0), "what", static_cast<int>(w1), "figure",
              static_cast<int>(w2), "aim", "verdict");
  std::printf("%s\n", std::string(w0 + w1 + w2 + 14, '-').c_str());
  for (const Row& r : rows)
    std::printf("%-*s | %-*s | %-*s | %s\n", static_cast<int>(w0), r.what.c_str(), static_cast<int>(w1),
                r.figure.c_str(), static_cast<int>(w2), r.aim.c_str(), r.verdict.c_str());
  std::printf("\nreport time %.1f s\n", seconds_since(start));
  return 0;
}
