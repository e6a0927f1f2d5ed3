// SimulatedRig: gonio-sim and goniod as real processes in a fresh temporary folder, for the
// end-to-end tests. gonio-sim starts first (it serves the rig and writes the resolved rig file
// with its real ports), then goniod on that file; both are waited for by their JSON ready lines
// (never a sleep) and stopped by their pids. Binary paths: the compile definitions GONIO_SIM_BIN,
// GONIOD_BIN and GONIO_SOURCE_DIR on the test target, unless the environment names other builds
// (gonio_sim_binary, goniod_binary).
#pragma once

#include <cstdint>
#include <memory>
#include <nlohmann/json.hpp>
#include <set>
#include <string>
#include <utility>
#include <vector>

#include "child_process.hpp"

namespace gonio::test {

// The gonio-sim and goniod a test runs: this build's, or GONIO_TEST_GONIO_SIM / GONIO_TEST_GONIOD
// when set (scripts/test.sh's tsan stage runs the end-to-end tests on ThreadSanitizer builds).
std::string gonio_sim_binary();
std::string goniod_binary();
// How many times slower than normal the processes under test run (GONIO_TEST_TIMING_SLOWDOWN,
// default 1): wall-clock bounds in tests are stretched by it.
double timing_slowdown();

struct RigOptions {
  double time_scale = 50;            // rig seconds per wall second (both processes)
  std::string sample_model = "ggx";  // gonio-sim --sample-model
  double alpha = 0.394;
  double eta = 1.51;
  std::string lit_from = "air";
  std::string faults_toml;           // non-empty: written to faults.toml, gonio-sim --faults
  std::vector<std::string> sim_args;  // more gonio-sim arguments (e.g. --sample-mixture 0.5:0.1,0.5:0.6)
  std::uint64_t seed = 1;
  std::string extra_rig_toml;        // appended to the rig file (after the [monitor] table)
  std::string base_rig;              // empty: GONIO_SOURCE_DIR/rigs/single-interface.toml
  bool start_goniod = true;          // false: only gonio-sim (e.g. to run goniod on a bad rig)
  // Words put before goniod's argv (e.g. a shell that ignores SIGXFSZ and execs "$@", so the pid
  // stays goniod's); empty: goniod is started directly.
  std::vector<std::string> goniod_wrapper;
};

class SimulatedRig {
 public:
  explicit SimulatedRig(RigOptions options = {});  // throws std::runtime_error with the logs' tail
  ~SimulatedRig();                                 // SIGTERM both, reap, remove the folder
  SimulatedRig(const SimulatedRig&) = delete;
  SimulatedRig& operator=(const SimulatedRig&) = delete;

  std::string url() const;  // http://127.0.0.1:PORT
  std::string token() const { return token_; }
  std::string token_file() const { return dir_ + "/goniod.token"; }
  std::string dir() const { return dir_; }
  std::string rig_file() const { return dir_ + "/resolved.toml"; }  // what goniod reads
  std::string source_rig_file() const { return dir_ + "/rig.toml"; }  // what gonio-sim reads
  std::string db_file() const { return dir_ + "/gonio.db"; }
  std::string command_log() const { return dir_ + "/commands.csv"; }
  std::string goniod_log() const { return dir_ + "/goniod.log"; }  // stderr of every goniod start
  std::string sim_log() const { return dir_ + "/gonio-sim.log"; }
  const nlohmann::json& sim_ready() const { return sim_ready_; }
  // gonio-sim's rig clock now: rig seconds since it started, the clock of its command log's
  // rig_time (its ready line's clock_start_ns and time_scale; one monotonic clock per machine).
  double sim_rig_time() const;
  // Polls sim_rig_time() until it reaches `rig_time`; throws std::runtime_error after timeout_s
  // wall seconds.
  void wait_for_sim_rig_time(double rig_time, double timeout_s) const;
  const RigOptions& options() const { return options_; }

  void kill_goniod();      // SIGKILL, reap
  void restart_goniod();   // stops a running goniod (SIGTERM), starts it on the same db and rig
  void stop_goniod();      // SIGTERM, reap
  bool goniod_running();
  pid_t goniod_pid() const;  // -1 when not started
  // For the next restart_goniod() (e.g. drop a resource-limit wrapper).
  void set_goniod_wrapper(std::vector<std::string> wrapper) { options_.goniod_wrapper = std::move(wrapper); }

  // The rig "loses power": SIGKILL gonio-sim and reap it (goniod keeps running).
  void kill_sim();
  // Starts gonio-sim again on the ports it served before (the resolved rig file), with a fresh
  // command log (command_logs() lists every one) and `faults_toml` (empty: no faults).
  void restart_sim(const std::string& faults_toml = "");
  pid_t sim_pid() const;
  std::vector<std::string> command_logs() const;  // command_log() first, then one per restart
  // Stops goniod, then gonio-sim (SIGTERM), and returns gonio-sim's final JSON line (rig_time ...).
  nlohmann::json stop();

  // HTTP on url(): status (0 if no answer) and the parsed JSON body (null if empty, the raw text
  // as a string if it is not JSON).
  std::pair<int, nlohmann::json> get(const std::string& path) const;
  std::pair<int, nlohmann::json> post(const std::string& path, const nlohmann::json& body,
                                      bool with_token = true) const;
  // POST of a raw body (for malformed requests).
  std::pair<int, nlohmann::json> post_raw(const std::string& path, const std::string& body,
                                          bool with_token = true) const;
  // Polls GET /v1/runs/{run} until its state is one of `states`; throws std::runtime_error naming
  // the last state after timeout_s (wall seconds).
  nlohmann::json wait_for_run_state(std::int64_t run, std::set<std::string> states, double timeout_s);

 private:
  void start_goniod();
  void start_sim(const std::vector<std::string>& args);
  RigOptions options_;
  int sim_restarts_ = 0;
  std::string dir_, token_;
  int port_ = 0;
  nlohmann::json sim_ready_;
  std::unique_ptr<ChildProcess> sim_, goniod_;
};

// The rows of a gonio-sim command log (header "rig_time,axis,unit,target_deg,kind").
struct CommandLogRow {
  double rig_time = 0;
  std::string axis;
  int unit = 0;
  double target_deg = 0;
  std::string kind;  // move | home | stop
};
std::vector<CommandLogRow> read_command_log(const std::string& path);

std::string read_text_file(const std::string& path);  // throws if it cannot be read
void write_text_file(const std::string& path, const std::string& text);

}  // namespace gonio::test
