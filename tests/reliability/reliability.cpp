#include "reliability.hpp"

#include <sqlite3.h>

#include <chrono>
#include <fstream>
#include <regex>
#include <stdexcept>
#include <thread>

#include "gonio/daemon/store.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::test::reliability {
namespace {

// One read-only connection; closed on every path out.
class ReadOnlyDb {
 public:
  explicit ReadOnlyDb(const std::string& path) {
    if (sqlite3_open_v2(path.c_str(), &db_, SQLITE_OPEN_READONLY, nullptr) != SQLITE_OK) {
      const std::string why = db_ ? sqlite3_errmsg(db_) : "out of memory";
      sqlite3_close(db_);
      throw std::runtime_error("cannot open " + path + " read-only: " + why);
    }
  }
  ~ReadOnlyDb() { sqlite3_close(db_); }
  ReadOnlyDb(const ReadOnlyDb&) = delete;
  ReadOnlyDb& operator=(const ReadOnlyDb&) = delete;

  // Runs `sql` with the run id bound to ?1 and calls `row` for each result row.
  template <class Row>
  void query(const char* sql, std::int64_t run, Row row) {
    sqlite3_stmt* stmt = nullptr;
    if (sqlite3_prepare_v2(db_, sql, -1, &stmt, nullptr) != SQLITE_OK)
      throw std::runtime_error(std::string("cannot prepare ") + sql + ": " + sqlite3_errmsg(db_));
    sqlite3_bind_int64(stmt, 1, run);
    int rc;
    while ((rc = sqlite3_step(stmt)) == SQLITE_ROW) row(stmt);
    sqlite3_finalize(stmt);
    if (rc != SQLITE_DONE) throw std::runtime_error(std::string("cannot read: ") + sqlite3_errmsg(db_));
  }

 private:
  sqlite3* db_ = nullptr;
};

std::string text_column(sqlite3_stmt* stmt, int i) {
  const unsigned char* t = sqlite3_column_text(stmt, i);
  return t ? reinterpret_cast<const char*>(t) : "";
}

}  // namespace

StoredRun read_run(const std::string& db, std::int64_t run) {
  ReadOnlyDb connection(db);
  StoredRun out;
  connection.query("SELECT state, reason FROM runs WHERE id = ?1", run, [&](sqlite3_stmt* s) {
    out.state = text_column(s, 0);
    out.reason = text_column(s, 1);
  });
  connection.query("SELECT idx, masked FROM planned_points WHERE run_id = ?1", run, [&](sqlite3_stmt* s) {
    ++out.planned;
    if (sqlite3_column_int(s, 1) != 0) out.masked.insert(sqlite3_column_int64(s, 0));
  });
  connection.query("SELECT point_idx, flags, retries FROM samples WHERE run_id = ?1 ORDER BY point_idx", run,
                   [&](sqlite3_stmt* s) {
                     StoredSample sample;
                     sample.point = sqlite3_column_int64(s, 0);
                     sample.flags = static_cast<std::uint32_t>(sqlite3_column_int64(s, 1));
                     sample.retries = sqlite3_column_int(s, 2);
                     out.samples.push_back(sample);
                   });
  return out;
}

std::vector<std::string> sample_set_problems(const StoredRun& stored) {
  std::vector<std::string> problems;
  std::map<std::int64_t, int> seen;
  for (const StoredSample& s : stored.samples) {
    if (s.point < 0 || s.point >= stored.planned)
      problems.push_back("sample for point " + std::to_string(s.point) + ", outside the plan's " +
                         std::to_string(stored.planned) + " points");
    if (++seen[s.point] == 2) problems.push_back("point " + std::to_string(s.point) + " stored twice");
  }
  for (std::int64_t p = 0; p < stored.planned; ++p)
    if (!seen.count(p)) problems.push_back("point " + std::to_string(p) + " missing");
  return problems;
}

std::vector<std::string> soft_limit_violations(const SimulatedRig& rig, int* moves) {
  const protocol::Rig config = protocol::load_rig(rig.rig_file());
  std::map<int, protocol::AxisConfig> by_unit;
  for (const auto& a : config.axes) by_unit[a.unit] = a;
  const double deg = 180.0 / 3.14159265358979323846;  // soft limits are radians, the log degrees
  std::vector<std::string> out;
  int n = 0;
  for (const std::string& log : rig.command_logs()) {
    for (const CommandLogRow& row : read_command_log(log)) {
      if (row.kind != "move") continue;
      ++n;
      const auto it = by_unit.find(row.unit);
      if (it == by_unit.end()) {
        out.push_back(log + ": command to unknown unit " + std::to_string(row.unit));
        continue;
      }
      const auto& limits = it->second.soft_limits;
      // 1e-6 deg: the log prints the controller's step-quantised target.
      if (row.target_deg < limits.min * deg - 1e-6 || row.target_deg > limits.max * deg + 1e-6)
        out.push_back(log + ": " + row.axis + " to " + std::to_string(row.target_deg) + " deg at rig time " +
                      std::to_string(row.rig_time));
    }
  }
  if (moves) *moves = n;
  return out;
}

FaultSightings faulted_points_from_log(const std::string& goniod_log, std::int64_t run) {
  std::ifstream in(goniod_log);
  const std::string prefix = " run " + std::to_string(run) + ": ";
  const std::regex stored(prefix + R"(point: point ([0-9]+) stored)");
  const std::regex engine_fault(prefix + R"(fault: point ([0-9]+): (.*))");
  const std::regex suspended(prefix + R"(state: suspended: point ([0-9]+): (.*))");
  // Driver lines (the Modbus link's retries and reconnects): "warning tcp HOST:PORT unit 2: ...".
  const std::regex link(R"( (warning|error) ((tcp|rtu) .*))");
  FaultSightings out;
  std::int64_t next = 0;  // the point being measured: one after the last stored
  bool active = false;
  std::string line;
  std::smatch m;
  while (std::getline(in, line)) {
    if (std::regex_search(line, m, stored)) {
      next = std::stoll(m[1]) + 1;
    } else if (std::regex_search(line, m, engine_fault) || std::regex_search(line, m, suspended)) {
      out.engine[std::stoll(m[1])].push_back(m[2]);
    } else if (line.find(prefix + "state: running") != std::string::npos ||
               line.find(prefix + "state: resuming") != std::string::npos ||
               line.find(prefix + "command: resume") != std::string::npos) {
      active = true;
    } else if (line.find(prefix + "state: ") != std::string::npos) {
      active = false;  // completed, suspended (not at a point), stopping
    } else if (line.find("signal ") != std::string::npos || line.find("goniod stopped") != std::string::npos) {
      active = false;  // the driver's delayed summaries at shutdown belong to no point
    } else if (active && std::regex_search(line, m, link)) {
      out.link[next].push_back(m[2]);
    }
  }
  return out;
}

std::string drive_to_end(SimulatedRig& rig, std::int64_t run, int max_resumes, double timeout_s,
                         std::vector<std::string>& reasons) {
  for (int resumes = 0;; ++resumes) {
    const nlohmann::json state =
        rig.wait_for_run_state(run, {"completed", "failed", "aborted", "suspended", "paused"}, timeout_s);
    const std::string name = state.at("state").get<std::string>();
    if (name != "suspended" || resumes >= max_resumes) return name;
    reasons.push_back(state.value("reason", std::string()));
    auto [status, body] = rig.post("/v1/runs/" + std::to_string(run) + "/resume", nlohmann::json::object());
    if (status != 202) throw std::runtime_error("resume refused (" + std::to_string(status) + "): " + body.dump());
  }
}

std::string flag_names(std::uint32_t flags) {
  static const std::pair<std::uint32_t, const char*> names[] = {
      {daemon::kFlagOverload, "overload"},   {daemon::kFlagBelowFloor, "below_floor"},
      {daemon::kFlagRetaken, "retaken"},     {daemon::kFlagPositionError, "position_error"},
      {daemon::kFlagFaulted, "faulted"},     {daemon::kFlagMasked, "masked"}};
  std::string out;
  for (const auto& [bit, name] : names)
    if (flags & bit) out += (out.empty() ? "" : "|") + std::string(name);
  return out.empty() ? "-" : out;
}

}  // namespace gonio::test::reliability
