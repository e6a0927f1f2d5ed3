#include "rig_harness.hpp"

#include <httplib.h>
#include <sys/stat.h>

#include <chrono>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <random>
#include <regex>
#include <sstream>
#include <stdexcept>
#include <thread>

#ifndef GONIO_SIM_BIN
#error "define GONIO_SIM_BIN, GONIOD_BIN and GONIO_SOURCE_DIR on the test target"
#endif

namespace gonio::test {

namespace {
std::string from_environment(const char* name, const char* built) {
  const char* value = std::getenv(name);
  return value && *value ? std::string(value) : std::string(built);
}
}  // namespace

std::string gonio_sim_binary() { return from_environment("GONIO_TEST_GONIO_SIM", GONIO_SIM_BIN); }
std::string goniod_binary() { return from_environment("GONIO_TEST_GONIOD", GONIOD_BIN); }
double timing_slowdown() {
  const char* value = std::getenv("GONIO_TEST_TIMING_SLOWDOWN");
  const double x = value ? std::atof(value) : 1.0;
  return x >= 1.0 ? x : 1.0;
}

namespace {

constexpr int kReadyTimeoutMs = 20000;  // generous: a loaded CI machine under sanitizers

// The [monitor] table goniod needs (the beam monitor behind a splitter: the incident reference).
constexpr const char* kMonitorTable = R"(
[monitor]
transport = "tcp"
endpoint = "127.0.0.1:0"
identity = "GONIO,PD-300"
ranges = [2e-9, 2e-8, 2e-7, 2e-6, 2e-5, 2e-4, 2e-3]
gains = [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]
range_settle = 0.05
timeout = 2.0
ratio = 0.01
)";

std::string tail(const std::string& path, std::size_t bytes = 2000) {
  std::ifstream in(path);
  std::stringstream s;
  s << in.rdbuf();
  std::string text = s.str();
  return text.size() > bytes ? text.substr(text.size() - bytes) : text;
}

std::string format_number(double v) {
  std::ostringstream s;
  s.precision(17);
  s << v;
  return s.str();
}

std::pair<int, nlohmann::json> to_reply(const httplib::Result& result) {
  if (!result) return {0, nlohmann::json()};
  nlohmann::json body;
  if (!result->body.empty()) {
    body = nlohmann::json::parse(result->body, nullptr, false);
    if (body.is_discarded()) body = result->body;
  }
  return {result->status, body};
}

}  // namespace

std::string read_text_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot read " + path);
  std::stringstream s;
  s << in.rdbuf();
  return s.str();
}

void write_text_file(const std::string& path, const std::string& text) {
  std::ofstream out(path, std::ios::trunc);
  out << text;
  if (!out.flush()) throw std::runtime_error("cannot write " + path);
}

std::vector<CommandLogRow> read_command_log(const std::string& path) {
  std::vector<CommandLogRow> rows;
  std::ifstream in(path);
  std::string line;
  bool header = true;
  while (std::getline(in, line)) {
    if (header) {  // "rig_time,axis,unit,target_deg,kind"
      header = false;
      if (line.rfind("rig_time", 0) == 0) continue;
    }
    if (line.empty()) continue;
    std::stringstream s(line);
    std::string field[5];
    for (auto& f : field) std::getline(s, f, ',');
    CommandLogRow row;
    row.rig_time = std::stod(field[0]);
    row.axis = field[1];
    row.unit = std::stoi(field[2]);
    row.target_deg = std::stod(field[3]);
    row.kind = field[4];
    rows.push_back(row);
  }
  return rows;
}

SimulatedRig::SimulatedRig(RigOptions options) : options_(std::move(options)) {
  const char* tmp = std::getenv("TMPDIR");
  std::string pattern = std::string(tmp && *tmp ? tmp : "/tmp") + "/gonio-e2e-XXXXXX";
  if (!::mkdtemp(pattern.data())) throw std::runtime_error("mkdtemp " + pattern + " failed");
  dir_ = pattern;

  const std::string base = options_.base_rig.empty()
                               ? std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml"
                               : options_.base_rig;
  std::string rig = read_text_file(base);
  // Every device endpoint on a port the kernel picks (gonio-sim writes the real ones out).
  rig = std::regex_replace(rig, std::regex(R"(endpoint = "127\.0\.0\.1:[0-9]+")"), R"(endpoint = "127.0.0.1:0")");
  if (rig.find("[monitor]") == std::string::npos) rig += kMonitorTable;
  rig += "\n" + options_.extra_rig_toml + "\n";
  write_text_file(source_rig_file(), rig);

  std::vector<std::string> sim_args{gonio_sim_binary(), "--rig", source_rig_file(), "--time-scale",
                                    format_number(options_.time_scale), "--write-rig", rig_file(),
                                    "--command-log", command_log(), "--seed",
                                    std::to_string(options_.seed), "--sample-model",
                                    options_.sample_model, "--alpha", format_number(options_.alpha),
                                    "--eta", format_number(options_.eta), "--lit-from", options_.lit_from};
  sim_args.insert(sim_args.end(), options_.sim_args.begin(), options_.sim_args.end());
  if (!options_.faults_toml.empty()) {
    write_text_file(dir_ + "/faults.toml", options_.faults_toml);
    sim_args.push_back("--faults");
    sim_args.push_back(dir_ + "/faults.toml");
  }

  // 32 random characters, mode 600 (goniod refuses a token file others may read).
  std::random_device device;
  std::mt19937_64 random(device());
  const std::string alphabet = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789";
  for (int i = 0; i < 32; ++i) token_ += alphabet[random() % alphabet.size()];
  write_text_file(token_file(), token_ + "\n");
  ::chmod(token_file().c_str(), 0600);

  try {
    start_sim(sim_args);
    if (options_.start_goniod) start_goniod();
  } catch (...) {
    goniod_.reset();
    sim_.reset();
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
    throw;
  }
}

SimulatedRig::~SimulatedRig() {
  goniod_.reset();  // SIGTERM and reap (ChildProcess's destructor)
  sim_.reset();
  if (!std::getenv("GONIO_KEEP_TEST_DIR")) {
    std::error_code ignored;
    std::filesystem::remove_all(dir_, ignored);
  }
}

void SimulatedRig::start_sim(const std::vector<std::string>& args) {
  sim_ = std::make_unique<ChildProcess>(args, sim_log());
  const auto line = sim_->wait_for_line("{", kReadyTimeoutMs);
  if (!line) throw std::runtime_error("gonio-sim gave no ready line; its stderr:\n" + tail(sim_log()));
  sim_ready_ = nlohmann::json::parse(*line);
}

double SimulatedRig::sim_rig_time() const {
  const auto now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                       std::chrono::steady_clock::now().time_since_epoch()).count();
  const auto start = sim_ready_.at("clock_start_ns").get<std::int64_t>();
  return static_cast<double>(now - start) * 1e-9 * sim_ready_.at("time_scale").get<double>();
}

void SimulatedRig::wait_for_sim_rig_time(double rig_time, double timeout_s) const {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  while (sim_rig_time() < rig_time) {
    if (std::chrono::steady_clock::now() > deadline)
      throw std::runtime_error("gonio-sim's clock did not reach rig time " + std::to_string(rig_time) +
                               " in " + std::to_string(timeout_s) + " s (it reads " +
                               std::to_string(sim_rig_time()) + ")");
    std::this_thread::sleep_for(std::chrono::milliseconds(5));  // polling the clock, as the run states
  }
}

void SimulatedRig::kill_sim() {
  if (sim_) sim_->kill();
}

pid_t SimulatedRig::sim_pid() const { return sim_ ? sim_->pid() : -1; }
pid_t SimulatedRig::goniod_pid() const { return goniod_ ? goniod_->pid() : -1; }

std::vector<std::string> SimulatedRig::command_logs() const {
  std::vector<std::string> logs{command_log()};
  for (int i = 1; i <= sim_restarts_; ++i) logs.push_back(dir_ + "/commands." + std::to_string(i) + ".csv");
  return logs;
}

void SimulatedRig::restart_sim(const std::string& faults_toml) {
  sim_.reset();  // SIGTERM if it still runs; reaped either way
  ++sim_restarts_;
  const std::string suffix = std::to_string(sim_restarts_);
  // The resolved rig file names the ports served before: the same endpoints goniod reconnects to.
  std::vector<std::string> args{gonio_sim_binary(), "--rig", rig_file(), "--time-scale",
                                format_number(options_.time_scale), "--command-log",
                                dir_ + "/commands." + suffix + ".csv", "--seed",
                                std::to_string(options_.seed + static_cast<std::uint64_t>(sim_restarts_)),
                                "--sample-model", options_.sample_model, "--alpha",
                                format_number(options_.alpha), "--eta", format_number(options_.eta),
                                "--lit-from", options_.lit_from};
  args.insert(args.end(), options_.sim_args.begin(), options_.sim_args.end());
  if (!faults_toml.empty()) {
    const std::string path = dir_ + "/faults." + suffix + ".toml";
    write_text_file(path, faults_toml);
    args.push_back("--faults");
    args.push_back(path);
  }
  start_sim(args);
}

void SimulatedRig::start_goniod() {
  std::vector<std::string> argv = options_.goniod_wrapper;
  for (const std::string& word : {goniod_binary(), std::string("--rig"), rig_file(), std::string("--db"),
                                  db_file(), std::string("--listen"), std::string("127.0.0.1:0"),
                                  std::string("--token-file"), token_file(), std::string("--time-scale"),
                                  format_number(options_.time_scale)})
    argv.push_back(word);
  goniod_ = std::make_unique<ChildProcess>(argv, goniod_log());
  // The ready line is a JSON object with "ready": true (its keys come sorted, so not first).
  std::optional<std::string> line;
  while ((line = goniod_->wait_for_line("{", kReadyTimeoutMs))) {
    const auto j = nlohmann::json::parse(*line, nullptr, false);
    if (!j.is_discarded() && j.value("ready", false)) break;
  }
  if (!line) {
    goniod_->terminate();
    throw std::runtime_error("goniod gave no ready line (exit " + std::to_string(goniod_->exit_code()) +
                             "); its stderr:\n" + tail(goniod_log()));
  }
  const auto ready = nlohmann::json::parse(*line);
  const std::string listen = ready.at("listen").get<std::string>();
  port_ = std::stoi(listen.substr(listen.rfind(':') + 1));
}

std::string SimulatedRig::url() const { return "http://127.0.0.1:" + std::to_string(port_); }

void SimulatedRig::kill_goniod() {
  if (goniod_) goniod_->kill();
}

void SimulatedRig::stop_goniod() {
  if (goniod_) goniod_->terminate();
}

bool SimulatedRig::goniod_running() { return goniod_ && goniod_->running(); }

void SimulatedRig::restart_goniod() {
  goniod_.reset();  // SIGTERM if it still runs; reaped either way
  start_goniod();
}

nlohmann::json SimulatedRig::stop() {
  goniod_.reset();
  if (!sim_) return nlohmann::json();
  sim_->terminate();
  nlohmann::json last;
  for (const auto& line : sim_->read_lines(2000)) {
    auto j = nlohmann::json::parse(line, nullptr, false);
    if (!j.is_discarded() && j.contains("stopped")) last = j;
  }
  sim_.reset();
  return last;
}

std::pair<int, nlohmann::json> SimulatedRig::get(const std::string& path) const {
  httplib::Client client("127.0.0.1", port_);
  client.set_connection_timeout(5);
  client.set_read_timeout(10);
  return to_reply(client.Get(path));
}

std::pair<int, nlohmann::json> SimulatedRig::post(const std::string& path, const nlohmann::json& body,
                                                  bool with_token) const {
  httplib::Client client("127.0.0.1", port_);
  client.set_connection_timeout(5);
  client.set_read_timeout(30);
  httplib::Headers headers;
  if (with_token) headers.emplace("Authorization", "Bearer " + token_);
  return to_reply(client.Post(path, headers, body.is_null() ? std::string() : body.dump(), "application/json"));
}

std::pair<int, nlohmann::json> SimulatedRig::post_raw(const std::string& path, const std::string& body,
                                                      bool with_token) const {
  httplib::Client client("127.0.0.1", port_);
  client.set_connection_timeout(5);
  client.set_read_timeout(30);
  httplib::Headers headers;
  if (with_token) headers.emplace("Authorization", "Bearer " + token_);
  return to_reply(client.Post(path, headers, body, "application/json"));
}

nlohmann::json SimulatedRig::wait_for_run_state(std::int64_t run, std::set<std::string> states,
                                                double timeout_s) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::duration<double>(timeout_s);
  nlohmann::json last;
  int last_status = 0;
  for (;;) {
    auto [status, body] = get("/v1/runs/" + std::to_string(run));
    last_status = status;
    last = body;
    if (status == 200 && body.is_object() && body.contains("state") &&
        states.count(body["state"].get<std::string>()))
      return body;
    if (std::chrono::steady_clock::now() > deadline) break;
    // Polling a condition (the API has no blocking wait): 10 ms between GETs.
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  throw std::runtime_error("run " + std::to_string(run) + " did not reach the wanted state in " +
                           std::to_string(timeout_s) + " s; last answer " + std::to_string(last_status) +
                           ": " + last.dump());
}

}  // namespace gonio::test
