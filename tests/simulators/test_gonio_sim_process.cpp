// gonio-sim as a real process: started with a rig file whose ports are 0, it names its endpoints in
// the ready line (read, never slept for); one axis answers raw libmodbus and moves, the detector
// answers on TCP with the ground-truth photocurrent; SIGTERM stops it with status 0 and a final
// line. Bad arguments give a clear message and status 2.
#include <fcntl.h>
#include <modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <signal.h>
#include <spawn.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <arpa/inet.h>
#include <unistd.h>

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/protocol/rig.hpp"
#include "gonio/sim/optics.hpp"

extern char** environ;

namespace {

std::string read_file(const std::string& path) {
  std::ifstream in(path);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string temp_dir() {
  std::string pattern = (std::filesystem::temp_directory_path() / "gonio-sim-test-XXXXXX").string();
  if (!mkdtemp(pattern.data())) throw std::runtime_error("mkdtemp failed");
  return pattern;
}

// A child gonio-sim with its stdout on a pipe and its stderr in a file.
class SimProcess {
 public:
  explicit SimProcess(const std::vector<std::string>& args, const std::string& stderr_path) {
    int fds[2];
    if (pipe(fds) != 0) throw std::runtime_error("pipe failed");
    posix_spawn_file_actions_t actions;
    posix_spawn_file_actions_init(&actions);
    posix_spawn_file_actions_adddup2(&actions, fds[1], STDOUT_FILENO);
    posix_spawn_file_actions_addclose(&actions, fds[0]);
    posix_spawn_file_actions_addopen(&actions, STDERR_FILENO, stderr_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
    std::vector<std::string> argv_text = {GONIO_SIM_BIN};
    argv_text.insert(argv_text.end(), args.begin(), args.end());
    std::vector<char*> argv;
    for (auto& arg : argv_text) argv.push_back(arg.data());
    argv.push_back(nullptr);
    const int error = posix_spawn(&pid_, GONIO_SIM_BIN, &actions, nullptr, argv.data(), environ);
    posix_spawn_file_actions_destroy(&actions);
    close(fds[1]);
    out_ = fds[0];
    if (error != 0) throw std::runtime_error("cannot start gonio-sim");
  }
  ~SimProcess() {
    if (pid_ > 0) {
      kill(pid_, SIGKILL);  // only when a test failed before stopping it
      waitpid(pid_, nullptr, 0);
    }
    if (out_ >= 0) close(out_);
  }
  pid_t pid() const { return pid_; }

  // One line of stdout; "" on end of file or when nothing came within the guard time.
  std::string read_line(int guard_ms = 30000) {
    while (true) {
      const auto newline = buffer_.find('\n');
      if (newline != std::string::npos) {
        std::string line = buffer_.substr(0, newline);
        buffer_.erase(0, newline + 1);
        return line;
      }
      pollfd fd{out_, POLLIN, 0};
      if (poll(&fd, 1, guard_ms) <= 0) return "";
      char chunk[4096];
      const ssize_t n = read(out_, chunk, sizeof chunk);
      if (n <= 0) return "";
      buffer_.append(chunk, static_cast<std::size_t>(n));
    }
  }

  int terminate_and_wait(int signal_number) {
    kill(pid_, signal_number);
    return wait_exit();
  }
  int wait_exit() {
    int status = 0;
    waitpid(pid_, &status, 0);
    pid_ = -1;
    return WIFEXITED(status) ? WEXITSTATUS(status) : -WTERMSIG(status);
  }

 private:
  pid_t pid_ = -1;
  int out_ = -1;
  std::string buffer_;
};

// A line-oriented TCP client for the detector.
class LineClient {
 public:
  explicit LineClient(const std::string& endpoint) {
    const auto at = gonio::protocol::split_host_port(endpoint);
    fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in address{};
    address.sin_family = AF_INET;
    address.sin_port = htons(static_cast<std::uint16_t>(at.port));
    inet_pton(AF_INET, at.host.c_str(), &address.sin_addr);
    if (connect(fd_, reinterpret_cast<sockaddr*>(&address), sizeof address) != 0)
      throw std::runtime_error("cannot connect to the detector at " + endpoint);
  }
  ~LineClient() { close(fd_); }
  std::string query(const std::string& line) {
    send_line(line);
    while (true) {
      const auto newline = buffer_.find('\n');
      if (newline != std::string::npos) {
        std::string reply = buffer_.substr(0, newline);
        buffer_.erase(0, newline + 1);
        if (!reply.empty() && reply.back() == '\r') reply.pop_back();
        return reply;
      }
      pollfd fd{fd_, POLLIN, 0};
      if (poll(&fd, 1, 10000) <= 0) return "<no reply>";
      char chunk[1024];
      const ssize_t n = recv(fd_, chunk, sizeof chunk, 0);
      if (n <= 0) return "<closed>";
      buffer_.append(chunk, static_cast<std::size_t>(n));
    }
  }
  void send_line(const std::string& line) {
    const std::string framed = line + "\n";
    ASSERT_EQ(send(fd_, framed.data(), framed.size(), MSG_NOSIGNAL), static_cast<ssize_t>(framed.size()));
  }

 private:
  int fd_ = -1;
  std::string buffer_;
};

std::string rig_with_free_ports(const std::string& dir) {
  std::string text = read_file(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  for (const std::string from : {"127.0.0.1:15020", "127.0.0.1:15020", "127.0.0.1:15025", "127.0.0.1:15026"})
    text.replace(text.find(from), from.size(), "127.0.0.1:0");
  const std::string path = dir + "/rig.toml";
  std::ofstream(path) << text;
  return path;
}

}  // namespace

TEST(GonioSimProcess, ServesTheRigAndStopsCleanlyOnSigterm) {
  const std::string dir = temp_dir();
  const std::string rig_path = rig_with_free_ports(dir);
  SimProcess sim({"--rig", rig_path, "--time-scale", "100", "--seed", "7", "--command-log", dir + "/commands.csv",
                  "--write-rig", dir + "/served.toml"},
                 dir + "/stderr.txt");
  const std::string ready_line = sim.read_line();
  ASSERT_FALSE(ready_line.empty()) << read_file(dir + "/stderr.txt");
  const auto ready = nlohmann::json::parse(ready_line);
  EXPECT_TRUE(ready["ready"].get<bool>());
  EXPECT_EQ(ready["pid"].get<long>(), static_cast<long>(sim.pid()));
  EXPECT_DOUBLE_EQ(ready["time_scale"].get<double>(), 100.0);
  ASSERT_EQ(ready["modbus_tcp"].size(), 1u);  // both axes share one controller box
  EXPECT_EQ(ready["modbus_tcp"][0]["units"], nlohmann::json({1, 2}));
  const std::string modbus_endpoint = ready["modbus_tcp"][0]["endpoint"];
  const std::string detector_endpoint = ready["detector"]["tcp"];
  EXPECT_NE(modbus_endpoint, "127.0.0.1:0");

  // The written rig is the same rig with the endpoints that exist.
  const auto served = gonio::protocol::load_rig(dir + "/served.toml");
  EXPECT_EQ(served.axes[0].endpoint, modbus_endpoint);
  EXPECT_EQ(served.axes[1].endpoint, modbus_endpoint);
  EXPECT_EQ(served.detector.endpoint, detector_endpoint);
  EXPECT_DOUBLE_EQ(served.axes[1].speed, gonio::protocol::load_rig(rig_path).axes[1].speed);
  // to_toml has no [simulator]: gonio-sim writes its own table after it, the one it read.
  EXPECT_EQ(gonio::sim::load_simulator_config(dir + "/served.toml"), gonio::sim::load_simulator_config(rig_path));
  EXPECT_NE(read_file(dir + "/served.toml").find("\n[simulator]\n"), std::string::npos);

  // Raw libmodbus: identity of unit 2, then a move of the detector arm to 180 deg.
  const auto at = gonio::protocol::split_host_port(modbus_endpoint);
  modbus_t* ctx = modbus_new_tcp(at.host.c_str(), at.port);
  ASSERT_NE(ctx, nullptr);
  ASSERT_EQ(modbus_connect(ctx), 0) << modbus_strerror(errno);
  modbus_set_slave(ctx, 2);
  std::uint16_t ident[5] = {};
  ASSERT_EQ(modbus_read_registers(ctx, 100, 5, ident), 5) << modbus_strerror(errno);
  std::string model;
  for (int i = 0; i < 4; ++i) {
    model += static_cast<char>(ident[i] >> 8);
    model += static_cast<char>(ident[i] & 0xff);
  }
  EXPECT_EQ(model, "GOAX-100");
  const std::int32_t target_steps = 180000;  // 180 deg at 1000 steps/deg
  const std::uint16_t target[2] = {static_cast<std::uint16_t>(static_cast<std::uint32_t>(target_steps) >> 16),
                                   static_cast<std::uint16_t>(target_steps & 0xffff)};
  ASSERT_EQ(modbus_write_registers(ctx, 2, 2, target), 2) << modbus_strerror(errno);
  ASSERT_EQ(modbus_write_register(ctx, 0, 1), 1) << modbus_strerror(errno);
  std::uint16_t regs[6] = {};
  int polls = 0;
  do {  // wait on the axis's own in-position bit
    ASSERT_EQ(modbus_read_registers(ctx, 0, 6, regs), 6) << modbus_strerror(errno);
    ASSERT_LT(++polls, 200000) << "the axis never arrived";
  } while ((regs[1] & 1u) != 0 || (regs[1] & 2u) == 0);
  const auto position = static_cast<std::int32_t>((static_cast<std::uint32_t>(regs[4]) << 16) | regs[5]);
  EXPECT_NEAR(position, target_steps, 10);
  modbus_close(ctx);
  modbus_free(ctx);

  // The detector: identity, then a reading of the straight-through beam through the sample.
  LineClient detector(detector_endpoint);
  EXPECT_EQ(detector.query("*IDN?").rfind("GONIO,PD-300", 0), 0u);
  detector.send_line("CONF:RANGE 4");  // 20 uA full scale
  detector.send_line("CONF:INT 0.1");
  (void)detector.query("READ?");  // the first may still see the range-change transient
  const std::string reading = detector.query("READ?");
  const double value = std::stod(reading.substr(0, reading.find(',')));
  const auto rig = gonio::protocol::load_rig(rig_path);
  const auto simulator = gonio::sim::load_simulator_config(rig_path);
  const gonio::sim::Optics truth(
      gonio::sim::optics_from_rig(rig, simulator, gonio::sim::SampleModel::ggx, 0.394, 1.51));
  gonio::analysis::AxisAngles pose;
  pose.detector = gonio::analysis::kPi;
  const double expected = truth.photocurrent(pose, 0.0) + simulator.dark_current;
  // Flicker 0.2 % rms dominates the noise at 3.9 uA: 1.5 % is over 7 sigma.
  EXPECT_NEAR(value / expected, 1.0, 0.015) << reading;

  // The command log's row for that move: rig_time,axis,unit,target_deg,kind.
  const std::string log = read_file(dir + "/commands.csv");
  EXPECT_NE(log.find(",detector,2,180,move\n"), std::string::npos) << log;

  ASSERT_EQ(sim.terminate_and_wait(SIGTERM), 0) << read_file(dir + "/stderr.txt");
  // The final line was written before the exit; it is still in the pipe.
  const auto final_line = nlohmann::json::parse(sim.read_line());
  EXPECT_TRUE(final_line["stopped"].get<bool>());
  EXPECT_EQ(final_line["signal"], "SIGTERM");
  EXPECT_GT(final_line["rig_time"].get<double>(), 0.0);
  EXPECT_GE(final_line["detector_queries"].get<int>(), 3);
  EXPECT_GE(final_line["modbus"]["requests"].get<int>(), 4);  // ident, target, control, polls
  std::filesystem::remove_all(dir);
}

TEST(GonioSimProcess, StopsOnSigintToo) {
  const std::string dir = temp_dir();
  SimProcess sim({"--rig", rig_with_free_ports(dir), "--time-scale", "1000"}, dir + "/stderr.txt");
  ASSERT_FALSE(sim.read_line().empty()) << read_file(dir + "/stderr.txt");
  EXPECT_EQ(sim.terminate_and_wait(SIGINT), 0);
  EXPECT_EQ(nlohmann::json::parse(sim.read_line())["signal"], "SIGINT");
  std::filesystem::remove_all(dir);
}

struct BadArguments {
  const char* title;
  std::vector<std::string> args;  // "RIG" is replaced by a good rig file, "BAD" by a bad one
  std::string words;              // must appear on stderr
};

class GonioSimBadArguments : public ::testing::TestWithParam<BadArguments> {};

TEST_P(GonioSimBadArguments, ExitWithStatusTwoAndSayWhy) {
  const std::string dir = temp_dir();
  const std::string good = rig_with_free_ports(dir);
  const std::string bad = dir + "/bad.toml";
  std::string text = read_file(good);
  text.replace(text.find("speed = 30.0"), 12, "sped = 30.0");
  std::ofstream(bad) << text;
  // goniod does not read [simulator]; gonio-sim checks it at its start.
  std::string bad_simulator_text = read_file(good);
  bad_simulator_text.replace(bad_simulator_text.find("source_power = 1.0e-3"), 21, "source_power = -1.0");
  const std::string bad_simulator = dir + "/bad_sim.toml";
  std::ofstream(bad_simulator) << bad_simulator_text;
  const std::string bad_faults = dir + "/faults.toml";
  std::ofstream(bad_faults) << "[[fault]]\nkind = \"modbus.nonsense\"\n";
  std::vector<std::string> args = GetParam().args;
  for (auto& arg : args) {
    if (arg == "RIG") arg = good;
    if (arg == "BAD") arg = bad;
    if (arg == "BAD_FAULTS") arg = bad_faults;
    if (arg == "BAD_SIMULATOR") arg = bad_simulator;
  }
  SimProcess sim(args, dir + "/stderr.txt");
  const std::string ready = sim.read_line();
  EXPECT_EQ(ready, "");  // no ready line
  if (!ready.empty()) sim.terminate_and_wait(SIGTERM);  // it served the rig: stop it, not wait forever
  else EXPECT_EQ(sim.wait_exit(), 2);
  const std::string err = read_file(dir + "/stderr.txt");
  EXPECT_NE(err.find(GetParam().words), std::string::npos) << err;
  std::filesystem::remove_all(dir);
}

INSTANTIATE_TEST_SUITE_P(
    Refusals, GonioSimBadArguments,
    ::testing::Values(BadArguments{"no_rig", {}, "--rig is required"},
                      BadArguments{"missing_rig_file", {"--rig", "/nonexistent/rig.toml"}, "/nonexistent/rig.toml"},
                      BadArguments{"bad_rig_file", {"--rig", "BAD"}, "bad.toml:"},
                      BadArguments{"bad_model", {"--rig", "RIG", "--sample-model", "lambert"}, "--sample-model"},
                      BadArguments{"bad_time_scale", {"--rig", "RIG", "--time-scale", "-3"}, "--time-scale"},
                      BadArguments{"unknown_option", {"--rig", "RIG", "--speed", "3"}, "--speed"},
                      BadArguments{"bad_alpha", {"--rig", "RIG", "--alpha", "0"}, "--alpha: must be a positive number"},
                      BadArguments{"bad_fault_script", {"--rig", "RIG", "--faults", "BAD_FAULTS"}, "faults.toml"},
                      BadArguments{"bad_simulator_table", {"--rig", "BAD_SIMULATOR"},
                                   "source_power = -1.0 in [simulator] must be positive"},
                      BadArguments{"one_component_mixture", {"--rig", "RIG", "--sample-mixture", "1:0.3"},
                                   "at least two components"},
                      BadArguments{"mixture_not_summing_to_one", {"--rig", "RIG", "--sample-mixture", "0.5:0.1,0.6:0.5"},
                                   "weights sum to 1.1"},
                      BadArguments{"mixture_not_pairs", {"--rig", "RIG", "--sample-mixture", "0.5,0.5"},
                                   "is not WEIGHT:ALPHA"},
                      BadArguments{"two_truths", {"--rig", "RIG", "--multiple-scattering", "--sample-mixture", "0.5:0.1,0.5:0.5"},
                                   "at most 1 options be given from [--multiple-scattering"},
                      BadArguments{"table_without_columns", {"--rig", "RIG", "--sample-table", "BAD_FAULTS"},
                                   "no column 'theta_i'"}),
    [](const ::testing::TestParamInfo<BadArguments>& param_info) { return std::string(param_info.param.title); });

TEST(GonioSimProcess, APortInUseIsAFailureToServeWithStatusOne) {
  const std::string dir = temp_dir();
  // Hold a port, then ask gonio-sim to serve the detector on it.
  const int holder = socket(AF_INET, SOCK_STREAM, 0);
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = 0;
  inet_pton(AF_INET, "127.0.0.1", &address.sin_addr);
  ASSERT_EQ(bind(holder, reinterpret_cast<sockaddr*>(&address), sizeof address), 0);
  ASSERT_EQ(listen(holder, 1), 0);
  socklen_t length = sizeof address;
  getsockname(holder, reinterpret_cast<sockaddr*>(&address), &length);
  const std::string taken = "127.0.0.1:" + std::to_string(ntohs(address.sin_port));
  const std::string rig_path = rig_with_free_ports(dir);
  std::string text = read_file(rig_path);
  const std::string detector_line = "endpoint = \"127.0.0.1:0\"      # serial";
  ASSERT_NE(text.find(detector_line), std::string::npos);
  text.replace(text.find(detector_line), detector_line.size(), "endpoint = \"" + taken + "\"      # serial");
  std::ofstream(rig_path) << text;
  SimProcess sim({"--rig", rig_path}, dir + "/stderr.txt");
  EXPECT_EQ(sim.read_line(), "");
  EXPECT_EQ(sim.wait_exit(), 1);
  const std::string err = read_file(dir + "/stderr.txt");
  EXPECT_NE(err.find("cannot start the simulated rig"), std::string::npos) << err;
  EXPECT_NE(err.find(taken), std::string::npos) << err;
  close(holder);
  std::filesystem::remove_all(dir);
}
