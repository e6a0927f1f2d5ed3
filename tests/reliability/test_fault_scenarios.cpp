// Table-driven fault scenarios, end to end: gonio-sim serves the rig with a fault script, goniod
// runs the short reliability plan (30 points) against it. Each scenario's fault positions come from
// a seeded RNG (the seed and the script are printed with every result, so a failure reproduces with
// the same script: the simulator's faults are deterministic per script and seed). For each:
// - the run completes, or suspends with a stated reason and completes after POST resume;
// - the stored samples (read from goniod's SQLite file, read-only) are exactly the planned points;
// - every point where goniod's log shows a fault the engine saw carries a flag or a retry count;
// - the scripted faults really fired (gonio-sim's final counts, the command log);
// - no command in gonio-sim's command log targets beyond a soft limit.
#include <gtest/gtest.h>

#include <cstdio>
#include <random>
#include <set>
#include <filesystem>
#include <sstream>
#include <stdlib.h>

#include "gonio/daemon/store.hpp"
#include "reliability.hpp"

namespace gonio::test::reliability {
namespace {

constexpr double kTimeScale = 300;  // rig seconds per wall second: a 30-point run in ~1-2 s
constexpr int kMaxResumes = 20;  // an operator resuming at once, while a disconnect may still last

// Events of each fault site over one run of the plan (gonio-sim's final line, "fault_script"
// "events", 30 points): 84-126 Modbus requests to the sample axis in the scenarios that do not
// fault it (unit 1: it is commanded only when the incidence changes, so these are mostly polls,
// and fewer the slower the machine: 84-94 under ASan) and 240-270 to the detector arm (unit 2),
// 60 moves of the arm (2 per point: the backlash take-up then the target), ~65 detector queries.
// Fault positions are drawn inside these; the arm's clear of homing.
struct Range {
  int low, high;
};
constexpr Range kSampleRequests{30, 65};
constexpr Range kArmRequests{40, 170};
constexpr Range kDetectorMoves{4, 50};
constexpr Range kDetectorQueries{10, 45};

struct FaultSpec {
  std::string kind;
  int unit = 0;           // 0: no unit key
  Range after{0, 0};      // `after` drawn uniformly in [low, high]; {0, 0}: no after key
  int count = 1;
  std::string extra;      // further keys, TOML
};

enum class Expect { complete, suspend, either };

struct Scenario {
  Scenario(std::string name_, std::uint64_t seed_, std::vector<FaultSpec> faults_, Expect expect_ = Expect::either,
           std::string reason_word_ = "", bool overload_expected_ = false, bool rtu_ = false,
           bool applied_motion_arm_ = false)
      : name(std::move(name_)), seed(seed_), faults(std::move(faults_)), expect(expect_),
        reason_word(std::move(reason_word_)), overload_expected(overload_expected_), rtu(rtu_),
        applied_motion_arm(applied_motion_arm_) {}
  std::string name;
  std::uint64_t seed;
  std::vector<FaultSpec> faults;
  Expect expect;
  std::string reason_word;  // a suspension's reason must name this (when it must suspend)
  bool overload_expected;
  bool rtu;                 // the sample axis on a Modbus RTU line (a pty) instead of TCP
  bool applied_motion_arm;  // the detector arm (unit 2) an Applied Motion drive (its twin)
};

void PrintTo(const Scenario& scenario, std::ostream* out) { *out << scenario.name << " (seed " << scenario.seed << ")"; }

std::string script_of(const Scenario& scenario, std::vector<std::int64_t>& afters) {
  std::mt19937_64 random(scenario.seed);
  std::ostringstream out;
  for (const FaultSpec& f : scenario.faults) {
    out << "[[fault]]\nkind = \"" << f.kind << "\"\n";
    if (f.unit) out << "unit = " << f.unit << "\n";
    std::int64_t after = -1;
    if (f.after.high > 0) {
      after = std::uniform_int_distribution<int>(f.after.low, f.after.high)(random);
      out << "after = " << after << "\n";
    }
    afters.push_back(after);
    if (f.count != 1) out << "count = " << f.count << "\n";
    out << f.extra;
  }
  return out.str();
}

// The example rig with the sample axis on its own Modbus RTU line (gonio-sim serves it on a pty
// and links `device` to it; goniod opens it through libmodbus).
std::string rtu_rig(const std::string& folder) {
  std::string rig = read_text_file(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  const auto begin = rig.find("name = \"sample\"");
  const auto end = rig.find("[[axis]]", begin);
  std::string axis = rig.substr(begin, end - begin);
  axis.replace(axis.find("driver = \"modbus-tcp\""), 21, "driver = \"modbus-rtu\"");
  const auto ep = axis.find("endpoint = ");
  axis.replace(ep, axis.find('\n', ep) - ep, "endpoint = \"" + folder + "/ttyGONIO-sample\"\nbaud = 115200");
  rig.replace(begin, end - begin, axis);
  const std::string path = folder + "/rtu-rig.toml";
  write_text_file(path, rig);
  return path;
}



// The example rig with the detector arm (unit 2) an Applied Motion drive: profile applied-motion,
// on the same TCP endpoint as the gonio-default sample axis.
std::string applied_motion_rig(const std::string& folder) {
  std::string rig = read_text_file(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  const auto begin = rig.find("name = \"detector\"");
  const auto at = rig.find("profile = \"gonio-default\"", begin);
  if (begin == std::string::npos || at == std::string::npos) throw std::runtime_error("the example rig changed");
  rig.replace(at, std::string("profile = \"gonio-default\"").size(), "profile = \"applied-motion\"");
  const std::string path = folder + "/applied-motion-rig.toml";
  write_text_file(path, rig);
  return path;
}

std::vector<Scenario> scenarios() {
  return {
      {"modbus_timeout_burst", 7001, {{"modbus.timeout", 2, kArmRequests, 3, ""}}},
      {"modbus_timeout_storm_past_link_retries", 7002, {{"modbus.timeout", 1, kSampleRequests, 6, ""}}},
      {"modbus_crc_tcp_garbled_frames", 7003, {{"modbus.crc", 2, kArmRequests, 2, ""}}},
      {"modbus_crc_rtu_line", 7004, {{"modbus.crc", 1, kSampleRequests, 2, ""}}, Expect::either, "", false, true},
      {"modbus_exception_busy", 7005, {{"modbus.exception", 1, kSampleRequests, 2, "code = 6\n"}}},
      // Which request the exception hits depends on how many polls a move took (wall-time noise):
      // a move's write suspends the run (not retryable), a poll inside homing or a retry may not.
      {"modbus_exception_illegal_address", 7006, {{"modbus.exception", 2, kArmRequests, 1, "code = 2\n"}}},
      {"modbus_connection_dropped", 7007, {{"modbus.drop", 2, kArmRequests, 1, ""}}},
      {"controller_reboot_mid_move", 7008, {{"axis.reboot", 2, kDetectorMoves, 1, ""}}, Expect::complete},
      {"stall_past_the_retries", 7009, {{"axis.stall", 2, kDetectorMoves, 12, ""}}, Expect::suspend, "stalled"},
      {"limit_switch_trip", 7010, {{"axis.limit", 2, kDetectorMoves, 1, ""}}, Expect::complete},
      {"detector_disconnect_and_reconnect", 7011,
       {{"detector.disconnect", 0, kDetectorQueries, 1, "duration = 10.0\n"}}},
      {"detector_garbled_replies", 7012, {{"detector.garble", 0, kDetectorQueries, 2, ""}}},
      {"detector_truncated_reply", 7013, {{"detector.truncate", 0, kDetectorQueries, 1, ""}}},
      {"detector_saturation", 7014, {{"detector.saturate", 0, kDetectorQueries, 3, ""}}, Expect::complete, "", true},
      {"source_drift_past_drift_limit", 7015, {{"source.drift", 0, {0, 0}, 1, "rate = 20.0\n"}}, Expect::suspend,
       "drifted"},
      {"combined_link_and_detector", 7016,
       {{"modbus.timeout", 2, kArmRequests, 2, ""},
        {"modbus.exception", 1, kSampleRequests, 1, "code = 6\n"},
        {"detector.garble", 0, kDetectorQueries, 1, ""},
        {"detector.saturate", 0, kDetectorQueries, 2, ""}}},
      {"combined_motion_power_and_drift", 7017,
       {{"axis.reboot", 2, kDetectorMoves, 1, ""},
        {"modbus.drop", 1, kSampleRequests, 1, ""},
        {"detector.disconnect", 0, kDetectorQueries, 1, "duration = 20.0\n"},
        {"source.drift", 0, {0, 0}, 1, "rate = 10.0\n"}},
       Expect::suspend, "drifted"},
      {"random_faults_everywhere", 7018,
       {{"modbus.timeout", 0, {0, 0}, 1, "probability = 0.004\n"},
        {"modbus.crc", 0, {0, 0}, 1, "probability = 0.004\n"},
        {"detector.garble", 0, {0, 0}, 1, "probability = 0.03\n"},
        {"axis.stall", 2, {0, 0}, 1, "probability = 0.03\n"}}},
      // The Applied Motion twin's own faults on the detector arm: a fatal alarm mid-move suspends
      // the run naming it; a power cycle (the drive comes back disabled, unhomed) is re-homed.
      {"applied_motion_over_current_mid_move", 7019,
       {{"axis.alarm", 2, kDetectorMoves, 1, "alarm = \"over_current\"\n"}}, Expect::suspend, "over-current", false,
       false, true},
      {"applied_motion_power_cycle_mid_move", 7020, {{"axis.reboot", 2, kDetectorMoves, 1, ""}}, Expect::complete, "",
       false, false, true},
  };
}

struct Outcome {
  std::string script, final_state, summary;
  std::vector<std::string> reasons;
  StoredRun stored;
  FaultSightings sightings;
  nlohmann::json sim_final;
  int detector_moves = 0;
};

Outcome run_scenario(const Scenario& scenario, std::vector<std::int64_t>& afters) {
  Outcome o;
  o.script = script_of(scenario, afters);
  RigOptions options;
  options.time_scale = kTimeScale;
  options.seed = scenario.seed;
  options.faults_toml = o.script;
  std::string rtu_folder;
  if (scenario.rtu || scenario.applied_motion_arm) {
    char pattern[] = "/tmp/gonio-rtu-XXXXXX";
    if (!::mkdtemp(pattern)) throw std::runtime_error("mkdtemp failed");
    rtu_folder = pattern;
    options.base_rig = scenario.rtu ? rtu_rig(rtu_folder) : applied_motion_rig(rtu_folder);
  }
  {
    SimulatedRig rig(options);
    const std::int64_t run = [&] {
      auto [status, body] = rig.post("/v1/runs", {{"plan_toml", read_text_file(std::string(GONIO_SOURCE_DIR) +
                                                                              "/tests/reliability/reliability-plan.toml")},
                                                  {"plan_name", "reliability"}});
      if (status != 201) throw std::runtime_error("plan refused: " + body.dump());
      return body.at("id").get<std::int64_t>();
    }();
    o.final_state = drive_to_end(rig, run, kMaxResumes, 90, o.reasons);
    // Every suspension is in the run's events too, with its reason.
    auto [ev_status, events] = rig.get("/v1/runs/" + std::to_string(run) + "/events");
    const std::string event_text = events.dump();
    for (const std::string& reason : o.reasons)
      EXPECT_NE(event_text.find(nlohmann::json(reason).dump().substr(1, 40)), std::string::npos)
          << "suspension reason not in the events: " << reason;
    int moves = 0;
    const auto bad = soft_limit_violations(rig, &moves);
    EXPECT_TRUE(bad.empty()) << bad.size() << " targets beyond a soft limit, first: " << bad.front();
    EXPECT_GT(moves, 0);
    for (const std::string& log : rig.command_logs())
      for (const CommandLogRow& row : read_command_log(log)) o.detector_moves += row.kind == "move" && row.unit == 2;
    o.sim_final = rig.stop();
    o.stored = read_run(rig.db_file(), run);
    o.sightings = faulted_points_from_log(rig.goniod_log(), run);
  }
  if (!rtu_folder.empty()) {
    std::error_code ignored;
    std::filesystem::remove_all(rtu_folder, ignored);
  }
  return o;
}

class FaultScenario : public ::testing::TestWithParam<Scenario> {};

TEST_P(FaultScenario, EndsWithExactlyThePlannedPointsAndFlagsFaultedOnes) {
  const Scenario& scenario = GetParam();
  std::vector<std::int64_t> afters;
  const Outcome o = run_scenario(scenario, afters);
  SCOPED_TRACE("scenario " + scenario.name + ", seed " + std::to_string(scenario.seed) + ", script:\n" + o.script);

  // Completes, or suspends with a stated reason and completes after resume.
  std::string all_reasons;
  for (const std::string& reason : o.reasons) all_reasons += "\n  " + reason;
  ASSERT_EQ(o.final_state, "completed") << "after " << o.reasons.size() << " resumes:" << all_reasons;
  ASSERT_EQ(o.stored.state, "completed");
  for (const std::string& reason : o.reasons) EXPECT_FALSE(reason.empty()) << "a suspension without a reason";
  if (scenario.expect == Expect::complete) {
    EXPECT_TRUE(o.reasons.empty()) << "suspended: " << o.reasons.front();
  }
  if (scenario.expect == Expect::suspend) {
    ASSERT_FALSE(o.reasons.empty()) << "expected a suspension naming '" << scenario.reason_word << "'";
    bool named = false;
    for (const std::string& reason : o.reasons) named = named || reason.find(scenario.reason_word) != std::string::npos;
    EXPECT_TRUE(named) << "no reason names '" << scenario.reason_word << "'; first: " << o.reasons.front();
    EXPECT_NE(o.reasons.front().find("resume"), std::string::npos) << "the reason does not say what to do";
  }

  // Exactly the planned points, each once.
  const auto problems = sample_set_problems(o.stored);
  EXPECT_TRUE(problems.empty()) << problems.size() << " problems, first: " << problems.front();
  EXPECT_EQ(static_cast<std::int64_t>(o.stored.samples.size()), o.stored.planned);

  // Every point the engine saw a fault at carries a flag or a retry count.
  std::map<std::int64_t, StoredSample> by_point;
  for (const StoredSample& s : o.stored.samples) by_point[s.point] = s;
  constexpr std::uint32_t marks = daemon::kFlagFaulted | daemon::kFlagRetaken;
  for (const auto& [point, why] : o.sightings.engine) {
    if (o.stored.masked.count(point) || !by_point.count(point)) continue;
    const StoredSample& s = by_point[point];
    EXPECT_TRUE(s.retries > 0 || (s.flags & marks)) << "point " << point << " faulted (" << why.front()
                                                    << ") but stored with flags " << flag_names(s.flags);
  }
  int overloads = 0;
  for (const StoredSample& s : o.stored.samples) overloads += (s.flags & daemon::kFlagOverload) != 0;
  if (scenario.overload_expected) {
    EXPECT_GT(overloads, 0) << "saturation left no overload flag";
  }

  // The scripted faults fired: gonio-sim counts each one's firings (and the events of each site,
  // to place an `after` within). A probabilistic fault may rightly never fire; the Modbus ones
  // together must.
  ASSERT_TRUE(o.sim_final.contains("fault_script")) << o.sim_final.dump();
  const nlohmann::json& script = o.sim_final.at("fault_script");
  const auto& modbus = o.sim_final.value("modbus", nlohmann::json::object());
  for (std::size_t i = 0; i < scenario.faults.size(); ++i) {
    const FaultSpec& f = scenario.faults[i];
    if (afters[i] >= 0) {
      EXPECT_GT(script.at("fired").at(i).get<int>(), 0)
          << f.kind << " after " << afters[i] << " never fired; events seen: " << script.at("events").dump();
    } else if (f.kind.rfind("modbus.", 0) == 0) {
      // A dropped connection shows as a second connection.
      EXPECT_GT(modbus.value("faults", 0) + modbus.value("connections", 1) - 1, 0) << f.kind << " never fired";
    }
  }

  // The report line.
  std::map<std::string, int> flags_seen;
  int retried = 0;
  for (const StoredSample& s : o.stored.samples) {
    if (s.flags) ++flags_seen[flag_names(s.flags)];
    retried += s.retries > 0;
  }
  std::ostringstream flags_text;
  for (const auto& [name, n] : flags_seen) flags_text << name << " x" << n << " ";
  std::printf("RESULT %s seed %llu: %s, %zu resumes, %zu/%lld samples, %d with retries, flags: %s| engine-seen faults at %zu "
              "points, link-only at %zu; sim %s\n",
              scenario.name.c_str(), static_cast<unsigned long long>(scenario.seed),
              o.reasons.empty() ? "completed" : "suspended+resumed", o.reasons.size(), o.stored.samples.size(),
              static_cast<long long>(o.stored.planned), retried, flags_text.str().c_str(), o.sightings.engine.size(),
              o.sightings.link.size(), o.sim_final.dump().c_str());
  for (const std::string& reason : o.reasons) std::printf("  suspended: %s\n", reason.c_str());
  std::printf("  script:\n%s", o.script.c_str());
}

INSTANTIATE_TEST_SUITE_P(Reliability, FaultScenario, ::testing::ValuesIn(scenarios()),
                         [](const ::testing::TestParamInfo<Scenario>& param) { return param.param.name; });

// A CRC error, a dropped connection or a timeout that the Modbus link absorbs by its own retries
// flags the point it happened at. goniod starts the next point's move before it stores this one,
// so a link line logged after "point N-1 stored" belongs to point N (its move and reading) or to
// the early start of point N+1's move: one of the two carries the flag.
TEST(ReliabilityLink, LinkRetriesFlagTheirPoint) {
  const std::set<std::string> wanted{"modbus_crc_tcp_garbled_frames", "modbus_connection_dropped",
                                     "modbus_crc_rtu_line"};
  std::set<std::string> ran;
  for (const Scenario& scenario : scenarios()) {
    if (!wanted.contains(scenario.name)) continue;
    ran.insert(scenario.name);
    std::vector<std::int64_t> afters;
    const Outcome o = run_scenario(scenario, afters);
    SCOPED_TRACE("scenario " + scenario.name + ", seed " + std::to_string(scenario.seed) + ", script:\n" + o.script);
    ASSERT_EQ(o.final_state, "completed");
    EXPECT_FALSE(o.sightings.link.empty()) << "the link logged no retry: the fault did not fire";
    std::map<std::int64_t, StoredSample> by_point;
    for (const StoredSample& s : o.stored.samples) by_point[s.point] = s;
    for (const auto& [point, why] : o.sightings.link) {
      if (!by_point.count(point)) continue;
      auto flagged = [&](std::int64_t p) {
        const auto it = by_point.find(p);
        return it != by_point.end() && (it->second.retries > 0 || (it->second.flags & daemon::kFlagFaulted));
      };
      const StoredSample& s = by_point[point];
      EXPECT_TRUE(flagged(point) || flagged(point + 1))
          << "point " << point << ": the link logged '" << why.front() << "' but the sample has flags "
          << flag_names(s.flags) << " and " << s.retries << " retries, and the next point none either";
    }
  }
  EXPECT_EQ(ran, wanted) << "a scenario named here is no longer in scenarios()";
}

}  // namespace
}  // namespace gonio::test::reliability
