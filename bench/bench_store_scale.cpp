// The store and the API at scale (issue 12), scripts/perf.sh's second table:
//  - a database of 10,000 runs and 5 million samples (each with its planned point and its point
//    event, and each run with the real plan and rig texts), built by bulk inserts;
//  - goniod serving it on gonio-sim while the paper's sweep runs: p50/p99 latency of GET /v1/status
//    and GET /v1/runs (first page), against the same sweep on an empty database, and the sample
//    commit rate of the two sweeps (aim: no worse on the big one);
//  - goniod's start and idle CPU with the big database;
//  - the store alone: Store::commit_sample rate (one transaction per sample, synchronous=FULL) into
//    the big database against an empty one.
// Usage: bench_store_scale [--quick] [--runs N] [--samples N] [--time-scale S] [--keep DIR]
//   --quick: 1,000 runs and 500,000 samples. --keep DIR: build DIR/bench_store_scale.db once and
//   reuse it (each measurement works on a copy).
#include <httplib.h>
#include <sqlite3.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iterator>
#include <optional>
#include <sstream>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/daemon/store.hpp"
#include "store_fixture.hpp"
#include "rig_harness.hpp"

#ifndef GONIO_SOURCE_DIR
#error "define GONIO_SOURCE_DIR"
#endif

namespace {

namespace gd = gonio::daemon;
namespace gt = gonio::test;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;
using nlohmann::json;

std::string source(const std::string& relative) { return std::string(GONIO_SOURCE_DIR) + "/" + relative; }
double seconds_since(Clock::time_point t0) { return std::chrono::duration<double>(Clock::now() - t0).count(); }

std::string format(const char* fmt, double a, double b = 0, double c = 0, double d = 0) {
  char buffer[256];
  std::snprintf(buffer, sizeof buffer, fmt, a, b, c, d);
  return buffer;
}

struct Row {
  std::string what, figure, aim, verdict;
};
std::vector<Row> rows;
void add_row(std::string what, std::string figure, std::string aim = "", std::optional<bool> pass = {}) {
  rows.push_back({std::move(what), std::move(figure), std::move(aim), pass ? (*pass ? "PASS" : "MISS") : ""});
}

// ---- The big database ----

struct Sqlite {
  explicit Sqlite(const std::string& path) {
    if (sqlite3_open(path.c_str(), &db) != SQLITE_OK) throw std::runtime_error("open " + path + ": " + sqlite3_errmsg(db));
  }
  ~Sqlite() { sqlite3_close(db); }
  void exec(const std::string& sql) const {
    char* message = nullptr;
    if (sqlite3_exec(db, sql.c_str(), nullptr, nullptr, &message) != SQLITE_OK) {
      const std::string text = message ? message : "?";
      sqlite3_free(message);
      throw std::runtime_error(sql.substr(0, 60) + ": " + text);
    }
  }
  std::int64_t number(const std::string& sql) const {
    sqlite3_stmt* s = nullptr;
    if (sqlite3_prepare_v2(db, sql.c_str(), -1, &s, nullptr) != SQLITE_OK) return -1;
    const std::int64_t v = sqlite3_step(s) == SQLITE_ROW ? sqlite3_column_int64(s, 0) : -1;
    sqlite3_finalize(s);
    return v;
  }
  sqlite3* db = nullptr;
};

class Insert {
 public:
  Insert(const Sqlite& c, const char* sql) {
    if (sqlite3_prepare_v2(c.db, sql, -1, &s_, nullptr) != SQLITE_OK) throw std::runtime_error(sqlite3_errmsg(c.db));
  }
  ~Insert() { sqlite3_finalize(s_); }
  Insert& i(int k, std::int64_t v) { sqlite3_bind_int64(s_, k, v); return *this; }
  Insert& r(int k, double v) { sqlite3_bind_double(s_, k, v); return *this; }
  Insert& t(int k, const std::string& v) {
    sqlite3_bind_text(s_, k, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT);
    return *this;
  }
  void run() {
    if (sqlite3_step(s_) != SQLITE_DONE) throw std::runtime_error(sqlite3_errmsg(sqlite3_db_handle(s_)));
    sqlite3_reset(s_);
  }

 private:
  sqlite3_stmt* s_ = nullptr;
};

// `runs` completed runs of samples/runs points each, as goniod leaves them: the run with its plan
// and rig texts, its planned points, one sample and one point event per point, three state events.
void build_database(const std::string& path, int runs, std::int64_t samples) {
  for (const char* suffix : {"", "-wal", "-shm"}) fs::remove(path + suffix);
  { gd::Store store(path); }  // the schema, at the current version
  Sqlite c(path);
  c.exec("PRAGMA synchronous=OFF");  // a build, not a run: durability is not the question here
  c.exec("PRAGMA cache_size=-262144");
  const std::string plan = gt::read_text_file(source("plans/quick-normal.toml"));  // no [fit]: nothing owed
  const std::string rig = gt::read_text_file(source("rigs/single-interface.toml"));
  Insert run(c, "INSERT INTO runs (id, state, reason, plan_name, plan_toml, rig_toml, sample_json, software_version, "
                "estimated_rig_time, cursor, point_count, sample_count) VALUES (?,?,?,?,?,?,?,?,?,?,?,?)");
  Insert point(c, "INSERT INTO planned_points (run_id, idx, theta_i, theta_o, phi_o, lit_from, side, axes_json, masked, "
                  "mask_reason) VALUES (?,?,?,?,0,'air','transmission',?,0,'')");
  Insert sample(c, "INSERT INTO samples (run_id, point_idx, rig_time, raw_signal, raw_std, repeats, range, gain, dark_id, "
                   "reference_id, bsdf, bsdf_sigma, cos_corrected, readback_json, retries, position_error, flags) "
                   "VALUES (?,?,?,?,0,2,4,1.0,0,0,?,?,?,?,0,0.001,0)");
  Insert event(c, "INSERT INTO events (run_id, kind, message, data_json) VALUES (?,?,?,?)");
  const std::int64_t per_run = samples / runs;
  c.exec("BEGIN");
  for (int id = 1; id <= runs; ++id) {
    const std::int64_t n = per_run + (id <= samples % runs ? 1 : 0);
    run.i(1, id).t(2, id % 50 == 0 ? "aborted" : "completed").t(3, id % 50 == 0 ? "aborted by the operator" : "");
    run.t(4, "quick-normal").t(5, plan).t(6, rig).t(7, R"({"name":"ground glass","index":1.51})").t(8, "0.1.0");
    run.r(9, 16.2).i(10, n).i(11, n).i(12, n).run();
    event.i(1, id).t(2, "state").t(3, "queued").t(4, R"({"state":"queued"})").run();
    event.i(1, id).t(2, "state").t(3, "running").t(4, R"({"state":"running"})").run();
    for (std::int64_t k = 0; k < n; ++k) {
      const double theta_o = -80.0 + 160.0 * static_cast<double>(k) / static_cast<double>(n);
      point.i(1, id).i(2, k).r(3, 0.0).r(4, theta_o).t(5, R"({"sample":0.0,"detector":)" + std::to_string(180 + theta_o) + "}").run();
      const double bsdf = 17.0 / (1.0 + theta_o * theta_o);
      sample.i(1, id).i(2, k).r(3, 10.0 + 0.8 * static_cast<double>(k)).r(4, 1e-6 * bsdf).r(5, bsdf).r(6, 0.01 * bsdf);
      sample.r(7, bsdf * std::cos(theta_o * 3.14159265358979 / 180)).t(8, R"({"sample":-0.001,"detector":180.002})").run();
      event.i(1, id).t(2, "point").t(3, "point " + std::to_string(k) + " stored");
      event.t(4, json{{"point", k}, {"done", k + 1}, {"total", n}, {"bsdf", bsdf}, {"sigma", 0.01 * bsdf}, {"flags", 0},
                      {"retries", 0}, {"rig_time", 0.8 * static_cast<double>(k)}, {"estimated_left", 12.5}}
                         .dump())
          .run();
    }
    event.i(1, id).t(2, "state").t(3, id % 50 == 0 ? "aborted" : "completed").t(4, "{}").run();
    if (id % 500 == 0) {
      c.exec("COMMIT");
      c.exec("BEGIN");
      std::fprintf(stderr, "\rbench_store_scale: %d / %d runs written", id, runs);
    }
  }
  c.exec("COMMIT");
  c.exec("PRAGMA wal_checkpoint(TRUNCATE)");
  std::fprintf(stderr, "\n");
}

bool database_matches(const std::string& path, int runs, std::int64_t samples) {
  if (!fs::exists(path)) return false;
  try {
    Sqlite c(path);
    return c.number("SELECT COUNT(*) FROM runs") == runs && c.number("SELECT SUM(sample_count) FROM runs") == samples &&
           c.number("PRAGMA user_version") == gd::Store::kSchemaVersion;
  } catch (const std::exception&) {
    return false;
  }
}

// ---- goniod serving it ----

struct Latency {
  std::vector<double> status_ms, runs_ms;
  int failures = 0;
};

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return std::nan("");
  std::sort(v.begin(), v.end());
  const auto k = static_cast<std::size_t>(std::ceil(p * static_cast<double>(v.size()))) - 1;
  return v[std::min(k, v.size() - 1)];
}

// While `keep_going`, alternates GET /v1/status and GET /v1/runs (the first page), one request
// every `pace`, each on a fresh connection (as gonioctl and curl make them); wall time of each.
void sample_latency(int port, const std::atomic<bool>& keep_going, Latency& out, std::chrono::milliseconds pace) {
  bool status = true;
  while (keep_going) {
    httplib::Client client("127.0.0.1", port);
    client.set_read_timeout(10, 0);
    const auto t0 = Clock::now();
    auto res = client.Get(status ? "/v1/status" : "/v1/runs");
    const double ms = 1e3 * seconds_since(t0);
    if (!res || res->status != 200) ++out.failures;
    else (status ? out.status_ms : out.runs_ms).push_back(ms);
    status = !status;
    std::this_thread::sleep_for(pace);  // the pace of a client polling, not a readiness wait
  }
}

double iso_seconds(const std::string& at) {  // "2026-12-13T04:59:46.766Z" -> seconds within the day
  if (at.size() < 23) return 0;
  return std::stod(at.substr(11, 2)) * 3600 + std::stod(at.substr(14, 2)) * 60 + std::stod(at.substr(17, 6));
}

struct SweepResult {
  bool ok = false;
  std::string failure;
  Latency latency;
  int points = 0;
  double commit_rate = 0;  // samples stored per wall second, first to last point event
  double wall = 0;         // seconds from submission to completed
};

SweepResult sweep(gt::SimulatedRig& rig) {
  SweepResult r;
  const int port = std::stoi(rig.url().substr(rig.url().rfind(':') + 1));
  std::atomic<bool> keep_going{true};
  std::thread sampler(sample_latency, port, std::cref(keep_going), std::ref(r.latency), std::chrono::milliseconds(10));
  try {
    const auto t0 = Clock::now();
    auto [status, body] = rig.post("/v1/runs", {{"plan_toml", gt::read_text_file(source("plans/paper.toml"))},
                                                {"plan_name", "paper.toml"}});
    if (status != 201) throw std::runtime_error("submission refused: " + body.dump());
    const std::int64_t run = body.at("id").get<std::int64_t>();
    const json done = rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, 600);
    r.wall = seconds_since(t0);
    keep_going = false;
    sampler.join();
    if (done.at("state") != "completed") throw std::runtime_error("the sweep ended " + done.dump());
    std::vector<double> at;
    std::string path = "/v1/runs/" + std::to_string(run) + "/events?limit=10000";
    for (;;) {
      auto [s, page] = rig.get(path);
      if (s != 200) throw std::runtime_error("events: " + page.dump());
      for (const auto& e : page.at("events"))
        if (e.at("kind") == "point") at.push_back(iso_seconds(e.at("at")));
      if (page.at("next").is_null()) break;
      path = "/v1/runs/" + std::to_string(run) + "/events?limit=10000&after=" + page.at("next").dump();
    }
    r.points = static_cast<int>(at.size());
    if (at.size() < 2 || at.back() <= at.front()) throw std::runtime_error("too few point events");
    r.commit_rate = static_cast<double>(at.size() - 1) / (at.back() - at.front());
    r.ok = true;
  } catch (const std::exception& e) {
    keep_going = false;
    if (sampler.joinable()) sampler.join();
    r.failure = e.what();
  }
  return r;
}

// goniod's CPU seconds (user + system) from /proc.
double cpu_seconds(pid_t pid) {
  std::ifstream in("/proc/" + std::to_string(pid) + "/stat");
  std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const auto close = text.rfind(')');
  if (close == std::string::npos) return std::nan("");
  std::istringstream fields(text.substr(close + 2));
  std::string f;
  double ticks = 0;
  for (int k = 3; k <= 15 && fields >> f; ++k)
    if (k == 14 || k == 15) ticks += std::stod(f);  // utime, stime
  return ticks / static_cast<double>(sysconf(_SC_CLK_TCK));
}

// ---- The store alone ----

double commit_rate(const std::string& path, double budget_seconds, int& committed) {
  gd::Store store(path);
  constexpr int kPoints = 20000;
  const std::int64_t id = gonio::bench::start_bench_run(store, kPoints);
  gd::SampleRecord s;
  s.run_id = id;
  s.readback_json = R"({"detector":180.001,"sample":-0.001})";
  gd::EventRecord e;
  e.run_id = id;
  e.kind = "point";
  const auto t0 = Clock::now();
  committed = 0;
  while (committed < kPoints && (committed < 50 || seconds_since(t0) < budget_seconds)) {
    s.point_index = committed;
    s.rig_time = committed;
    s.bsdf = 0.3;
    e.message = "point " + std::to_string(committed) + " stored";
    e.data_json = json{{"point", committed}, {"done", committed + 1}}.dump();
    store.commit_sample(s, committed + 1, &e);  // the engine's pattern: sample, cursor, event
    ++committed;
  }
  return committed / seconds_since(t0);
}

void latency_rows(const std::string& label, const SweepResult& r, bool aimed) {
  if (!r.ok) {
    add_row("API latency, " + label, "n/a: " + r.failure, aimed ? "<= 20 ms p99" : "", aimed ? std::optional<bool>(false) : std::nullopt);
    return;
  }
  for (const auto& [name, v] : {std::pair{"GET /v1/status", &r.latency.status_ms}, std::pair{"GET /v1/runs", &r.latency.runs_ms}}) {
    const double p99 = percentile(*v, 0.99);
    add_row(std::string(name) + ", " + label,
            format("p50 %.2f ms, p99 %.2f ms, max %.2f ms (%.0f requests", percentile(*v, 0.5), p99,
                   percentile(*v, 1.0), static_cast<double>(v->size())) +
                format(" during the sweep, %.0f failed)", r.latency.failures),
            aimed ? "<= 20 ms p99" : "", aimed ? std::optional<bool>(p99 <= 20.0) : std::nullopt);
  }
}

}  // namespace

int main(int argc, char** argv) {
  int runs = 10000;
  std::int64_t samples = 5000000;
  double time_scale = 25;
  std::string keep;
  for (int k = 1; k < argc; ++k) {
    const std::string a = argv[k];
    if (a == "--quick") {
      runs = 1000;
      samples = 500000;
    } else if (a == "--runs" && k + 1 < argc) {
      runs = std::max(1, std::atoi(argv[++k]));
    } else if (a == "--samples" && k + 1 < argc) {
      samples = std::max<std::int64_t>(1, std::atoll(argv[++k]));
    } else if (a == "--time-scale" && k + 1 < argc) {
      time_scale = std::atof(argv[++k]);
      if (!(time_scale > 0)) {
        std::fprintf(stderr, "bench_store_scale: --time-scale wants a number > 0\n");
        return 2;
      }
    } else if (a == "--keep" && k + 1 < argc) {
      keep = argv[++k];
    } else {
      std::fprintf(stderr,
                   "usage: bench_store_scale [--quick] [--runs N] [--samples N] [--time-scale S] [--keep DIR]\n"
                   "  --quick: 1000 runs, 500000 samples; --keep DIR: build DIR/bench_store_scale.db once, reuse it\n");
      return 2;
    }
  }
  const auto start = Clock::now();
  const std::string scale = std::to_string(runs) + " runs, " + std::to_string(samples) + " samples";
  try {
    gt::RigOptions options;
    options.time_scale = time_scale;

    // ---- The same sweep on an empty database ----
    std::fprintf(stderr, "bench_store_scale: the paper's sweep on an empty database at x%g ...\n", time_scale);
    SweepResult empty;
    {
      gt::SimulatedRig rig(options);
      empty = sweep(rig);
    }

    // ---- The big database ----
    options.start_goniod = false;
    gt::SimulatedRig rig(options);
    std::string master = rig.dir() + "/big.db";
    if (!keep.empty()) {
      fs::create_directories(keep);
      master = keep + "/bench_store_scale.db";
    }
    if (!database_matches(master, runs, samples)) {
      std::fprintf(stderr, "bench_store_scale: building %s (%s) ...\n", master.c_str(), scale.c_str());
      const auto t0 = Clock::now();
      build_database(master, runs, samples);
      const double took = seconds_since(t0);
      add_row("big database: build (bulk inserts, one transaction per 500 runs)",
              format("%.1f s, %.2f GB", took, static_cast<double>(fs::file_size(master)) / 1e9) + " (" + scale + ")");
    } else {
      add_row("big database: reused", master + format(" (%.2f GB, ", static_cast<double>(fs::file_size(master)) / 1e9) + scale + ")");
    }
    fs::copy_file(master, rig.db_file(), fs::copy_options::overwrite_existing);
    if (keep.empty()) fs::remove(master);

    const auto t0 = Clock::now();
    rig.restart_goniod();
    add_row("goniod start with the big database (to its ready line)", format("%.2f s", seconds_since(t0)));
    // Idle: nothing runs, nothing is asked.
    const double cpu0 = cpu_seconds(rig.goniod_pid());
    const auto idle0 = Clock::now();
    std::this_thread::sleep_for(std::chrono::seconds(3));  // the interval measured, not a readiness wait
    const double idle = (cpu_seconds(rig.goniod_pid()) - cpu0) / seconds_since(idle0);
    add_row("goniod idle CPU with the big database", format("%.2f %% of a core over 3 s", 100 * idle));

    std::fprintf(stderr, "bench_store_scale: the paper's sweep on the big database at x%g ...\n", time_scale);
    const SweepResult big = sweep(rig);
    latency_rows("empty database", empty, false);
    latency_rows("big database (" + scale + ")", big, true);
    if (empty.ok && big.ok) {
      add_row("sweep commit rate, empty database",
              format("%.1f samples/s (%.0f points, first to last point event)", empty.commit_rate, empty.points));
      const double ratio = big.commit_rate / empty.commit_rate;
      add_row("sweep commit rate, big database",
              format("%.1f samples/s (%.0f points): %.3f of the empty database's", big.commit_rate, big.points, ratio),
              ">= 0.95 of empty", ratio >= 0.95);
    }
    rig.stop();

    // ---- The store alone ----
    int n_big = 0, n_empty = 0;
    const double big_rate = commit_rate(rig.db_file(), 3.0, n_big);
    const std::string fresh = rig.dir() + "/empty.db";
    const double empty_rate = commit_rate(fresh, 3.0, n_empty);
    add_row("store: commit_sample rate, empty database",
            format("%.0f samples/s (%.3f ms each, %.0f commits; sample, cursor and event, synchronous=FULL)", empty_rate,
                   1e3 / empty_rate, n_empty));
    add_row("store: commit_sample rate, big database",
            format("%.0f samples/s (%.3f ms each, %.0f commits): %.2f of the empty database's", big_rate, 1e3 / big_rate,
                   n_big, big_rate / empty_rate));
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_store_scale: %s\n", e.what());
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
