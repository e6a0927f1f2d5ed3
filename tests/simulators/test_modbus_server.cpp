// ModbusServer over real wires: raw libmodbus clients on TCP and RTU (pty), and mbpoll run as a
// child process with exactly the commands of docs/devices/gonio-default.md.
#include <gtest/gtest.h>
#include <modbus/modbus.h>
#include <spawn.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <cerrno>
#include <chrono>
#include <fstream>
#include <map>
#include <regex>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "gonio/sim/modbus_server.hpp"
#include "controller_profiles.hpp"

extern char** environ;

using namespace gonio::sim;
using namespace gonio::test::gonio_default_map;  // the map as docs/devices/gonio-default.md writes it

namespace {

std::string source_dir() {
#ifdef GONIO_SOURCE_DIR
  return GONIO_SOURCE_DIR;
#else
  std::string file = __FILE__;  // <source>/tests/simulators/test_modbus_server.cpp
  for (int i = 0; i < 3; ++i) file = file.substr(0, file.find_last_of('/'));
  return file;
#endif
}

SimAxisConfig axis_config(const std::string& name, int unit) {
  SimAxisConfig config;
  config.name = name;
  config.unit = unit;
  config.speed = 30.0;
  config.acceleration = 60.0;
  return config;
}

// Polls the model (not the wire) until it is at rest; fails after 5 s of wall time.
void wait_at_rest(SimAxis& axis) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (axis.state().moving) {
    ASSERT_LT(std::chrono::steady_clock::now(), deadline) << "axis still moving";
    std::this_thread::yield();
  }
}

struct ChildResult {
  int exit_code = -1;
  std::string output;  // stdout and stderr together
};

// Runs a program to completion (mbpoll -1 exits after one request) and collects its output.
ChildResult run(const std::vector<std::string>& args) {
  int pipe_fds[2];
  if (::pipe(pipe_fds) != 0) return {};
  posix_spawn_file_actions_t actions;
  posix_spawn_file_actions_init(&actions);
  posix_spawn_file_actions_adddup2(&actions, pipe_fds[1], 1);
  posix_spawn_file_actions_adddup2(&actions, pipe_fds[1], 2);
  posix_spawn_file_actions_addclose(&actions, pipe_fds[0]);
  std::vector<char*> argv;
  for (const std::string& arg : args) argv.push_back(const_cast<char*>(arg.c_str()));
  argv.push_back(nullptr);
  pid_t pid = -1;
  const int rc = posix_spawnp(&pid, argv[0], &actions, nullptr, argv.data(), environ);
  posix_spawn_file_actions_destroy(&actions);
  ::close(pipe_fds[1]);
  ChildResult result;
  if (rc != 0) {
    ::close(pipe_fds[0]);
    result.output = "cannot start " + args[0];
    return result;
  }
  char buffer[4096];
  ssize_t n;
  while ((n = ::read(pipe_fds[0], buffer, sizeof buffer)) > 0)
    result.output.append(buffer, static_cast<std::size_t>(n));
  ::close(pipe_fds[0]);
  int status = 0;
  ::waitpid(pid, &status, 0);  // the child we started, by its pid
  result.exit_code = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

// mbpoll prints one "[reference]: value" line per value read.
std::map<int, long long> mbpoll_values(const std::string& output) {
  std::map<int, long long> values;
  static const std::regex line(R"(\[(\d+)\]:\s+(-?\d+))");
  for (std::sregex_iterator it(output.begin(), output.end(), line), end; it != end; ++it)
    values[std::stoi((*it)[1])] = std::stoll((*it)[2]);
  return values;
}

std::vector<std::string> split(const std::string& text) {
  std::istringstream in(text);
  std::vector<std::string> words;
  for (std::string word; in >> word;) words.push_back(word);
  return words;
}

// The mbpoll command lines of docs/devices/gonio-default.md, in order, without their comments.
std::vector<std::string> documented_mbpoll_commands() {
  std::ifstream in(source_dir() + "/docs/devices/gonio-default.md");
  std::vector<std::string> commands;
  for (std::string line; std::getline(in, line);) {
    if (line.rfind("mbpoll -m tcp", 0) != 0) continue;
    commands.push_back(line.substr(0, line.find('#')));
  }
  return commands;
}

struct TcpClient {
  modbus_t* ctx = nullptr;
  explicit TcpClient(int port, int unit = 1) {
    ctx = modbus_new_tcp("127.0.0.1", port);
    modbus_set_slave(ctx, unit);
    modbus_set_response_timeout(ctx, 1, 0);
    if (modbus_connect(ctx) != 0) ADD_FAILURE() << "connect: " << modbus_strerror(errno);
  }
  ~TcpClient() {
    modbus_close(ctx);
    modbus_free(ctx);
  }
};

std::int32_t i32(const std::uint16_t* words) {
  return static_cast<std::int32_t>((static_cast<std::uint32_t>(words[0]) << 16) | words[1]);
}

}  // namespace

TEST(ModbusServer, MbpollReadsAndWritesAsTheRegisterMapSays) {
  VirtualClock clock(1000.0);
  SimAxis sample(axis_config("sample", 1), clock);
  ModbusServer server(clock);
  const int port = server.add_tcp({&sample});
  ASSERT_GT(port, 0);
  const std::vector<std::string> commands = documented_mbpoll_commands();
  // Finds the documented command by what it does: its -r reference and the value it writes.
  auto command = [&](const std::string& reference, const std::string& write) {
    for (const std::string& line : commands) {
      std::vector<std::string> args = split(line);
      const auto r = std::find(args.begin(), args.end(), std::string("-r"));
      const auto dashes = std::find(args.begin(), args.end(), std::string("--"));
      const std::string value = dashes != args.end() && dashes + 1 != args.end() ? *(dashes + 1) : "";
      if (r == args.end() || r + 1 == args.end() || *(r + 1) != reference || value != write) continue;
      std::replace(args.begin(), args.end(), std::string("15020"), std::to_string(port));
      return args;
    }
    ADD_FAILURE() << "docs/devices/gonio-default.md has no mbpoll example for -r " << reference
                  << (write.empty() ? "" : " -- " + write);
    return std::vector<std::string>{"false"};
  };

  // 1. CONTROL..POSITION: six registers from wire address 0.
  ChildResult read = run(command("0", ""));
  ASSERT_EQ(read.exit_code, 0) << read.output;
  std::map<int, long long> values = mbpoll_values(read.output);
  ASSERT_EQ(values.size(), 6u) << read.output;
  EXPECT_EQ(values.begin()->first, 0);
  EXPECT_EQ(values[1], sample.state().status);
  EXPECT_TRUE(values[1] & status_bit::in_position);

  // 2. Identity and firmware.
  read = run(command("100", ""));
  ASSERT_EQ(read.exit_code, 0) << read.output;
  values = mbpoll_values(read.output);
  ASSERT_EQ(values.size(), 5u) << read.output;
  std::string model;
  for (int reference = 100; reference < 104; ++reference) {
    model += static_cast<char>(values[reference] >> 8);
    model += static_cast<char>(values[reference] & 0xff);
  }
  EXPECT_EQ(model, "GOAX-100");
  EXPECT_EQ(values[104], 103);

  // 3 and 4. TARGET = 5000 steps, then CONTROL = 1: the axis moves.
  ChildResult write = run(command("2", "5000"));
  ASSERT_EQ(write.exit_code, 0) << write.output;
  std::uint16_t target[2];
  ASSERT_EQ(sample.read_registers(reg::target, 2, target), 0);
  EXPECT_EQ(i32(target), 5000);
  write = run(command("0", "1"));
  ASSERT_EQ(write.exit_code, 0) << write.output;
  EXPECT_EQ(sample.state().move_count, 1);
  wait_at_rest(sample);

  // 5. POSITION read back as a 32-bit value.
  read = run(command("4", ""));
  ASSERT_EQ(read.exit_code, 0) << read.output;
  values = mbpoll_values(read.output);
  ASSERT_EQ(values.count(4), 1u) << read.output;
  EXPECT_EQ(values[4], 5000);
  EXPECT_NEAR(sample.state().position, 5.0, 1e-9);

  // CONTROL = 4 clears the rebooted bit.
  sample.reboot();
  EXPECT_TRUE(sample.state().status & status_bit::rebooted);
  write = run(command("0", "4"));
  ASSERT_EQ(write.exit_code, 0) << write.output;
  EXPECT_FALSE(sample.state().status & status_bit::rebooted);
}

TEST(ModbusServer, MbpollOverRtuPty) {
  VirtualClock clock(1000.0);
  SimAxis sample(axis_config("sample", 4), clock);
  ModbusServer server(clock);
  const std::string pty = server.add_rtu(sample, 115200);
  const ChildResult read = run({"mbpoll", "-m", "rtu", "-a", "4", "-b", "115200", "-P", "none",
                                "-r", "100", "-c", "5", "-0", "-1", pty});
  ASSERT_EQ(read.exit_code, 0) << read.output;
  std::map<int, long long> values = mbpoll_values(read.output);
  EXPECT_EQ(values[104], 103) << read.output;
  EXPECT_EQ(values[100], ('G' << 8) | 'O');
}

TEST(ModbusServer, ExceptionsAsDocumented) {
  VirtualClock clock(1000.0);
  SimAxis sample(axis_config("sample", 1), clock);
  ModbusServer server(clock);
  const int port = server.add_tcp({&sample});
  TcpClient client(port);
  std::uint16_t words[16];
  EXPECT_EQ(modbus_read_registers(client.ctx, 0, 16, words), -1);
  EXPECT_EQ(errno, EMBXILADD);
  EXPECT_EQ(modbus_write_register(client.ctx, reg::status, 1), -1);
  EXPECT_EQ(errno, EMBXILADD);
  EXPECT_EQ(modbus_write_register(client.ctx, reg::control, 42), -1);
  EXPECT_EQ(errno, EMBXILVAL);
  EXPECT_EQ(modbus_read_input_registers(client.ctx, 0, 1, words), -1);
  EXPECT_EQ(errno, EMBXILFUN);
  sample.reboot();  // latches FAULT_CODE 5: a move is busy until CONTROL = 4
  EXPECT_EQ(modbus_write_register(client.ctx, reg::control, 1), -1);
  EXPECT_EQ(errno, EMBXSBUSY);
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 15, words), 15);
  EXPECT_TRUE(words[reg::status] & status_bit::rebooted);
  EXPECT_EQ(words[reg::fault_code], 5);
  EXPECT_EQ(modbus_write_register(client.ctx, reg::control, 4), 1);
  EXPECT_EQ(modbus_write_register(client.ctx, reg::control, 1), 1);
  // Unknown unit on TCP: gateway exception 0B.
  modbus_set_slave(client.ctx, 9);
  EXPECT_EQ(modbus_read_registers(client.ctx, 0, 2, words), -1);
  EXPECT_EQ(errno, EMBXGTAR);
}

TEST(ModbusServer, UnitIdsSelectTheAxisOnOneConnection) {
  VirtualClock clock(1000.0);
  SimAxisConfig second = axis_config("detector", 2);
  second.initial_position = 12.345;
  SimAxis sample(axis_config("sample", 1), clock), detector(second, clock);
  ModbusServer server(clock);
  const int port = server.add_tcp({&sample, &detector});
  TcpClient client(port);
  std::uint16_t words[6];
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 6, words), 6);
  EXPECT_EQ(i32(words + reg::position), 0);
  modbus_set_slave(client.ctx, 2);
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 6, words), 6);
  EXPECT_EQ(i32(words + reg::position), 12345);
  // A move on unit 2 by function 16 (TARGET) and 06 (CONTROL), as the map says.
  const std::uint16_t target[2] = {0xffff, static_cast<std::uint16_t>(-2000 & 0xffff)};  // -2000
  ASSERT_EQ(modbus_write_registers(client.ctx, reg::target, 2, target), 2);
  ASSERT_EQ(modbus_write_register(client.ctx, reg::control, 1), 1);
  wait_at_rest(detector);
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 6, words), 6);
  EXPECT_EQ(i32(words + reg::position), -2000);
  EXPECT_TRUE(words[reg::status] & status_bit::in_position);
  EXPECT_NEAR(sample.state().position, 0.0, 1e-12);  // unit 1 untouched
  EXPECT_THROW(server.add_tcp({&sample, &sample}), std::runtime_error);
}

TEST(ModbusServer, ConcurrentTcpClients) {
  VirtualClock clock(1000.0);
  SimAxis sample(axis_config("sample", 1), clock);
  ModbusServer server(clock);
  const int port = server.add_tcp({&sample});
  std::atomic<int> good{0};
  std::vector<std::thread> threads;
  for (int c = 0; c < 4; ++c)
    threads.emplace_back([&] {
      TcpClient client(port);
      std::uint16_t words[6];
      for (int i = 0; i < 200; ++i)
        if (modbus_read_registers(client.ctx, 0, 6, words) == 6) ++good;
    });
  for (auto& thread : threads) thread.join();
  EXPECT_EQ(good.load(), 800);
  EXPECT_EQ(server.stats().connections, 4u);
  EXPECT_EQ(server.stats().replies, 800u);
}

TEST(ModbusServer, RtuReplyTakesTheLineTime) {
  VirtualClock clock(1.0);  // real time: the byte timing is what is measured
  SimAxis sample(axis_config("sample", 1), clock);
  ModbusServer server(clock);
  const std::string pty = server.add_rtu(sample, 115200);
  const auto endpoints = server.endpoints();
  ASSERT_EQ(endpoints.size(), 1u);
  EXPECT_EQ(endpoints[0].address, pty);
  EXPECT_EQ(endpoints[0].kind, "modbus-rtu");
  modbus_t* ctx = modbus_new_rtu(pty.c_str(), 115200, 'N', 8, 1);
  modbus_set_slave(ctx, 1);
  ASSERT_EQ(modbus_connect(ctx), 0) << modbus_strerror(errno);
  std::vector<double> times;
  std::uint16_t words[10];
  for (int i = 0; i < 15; ++i) {
    const auto start = std::chrono::steady_clock::now();
    ASSERT_EQ(modbus_read_registers(ctx, 0, 10, words), 10) << modbus_strerror(errno);
    times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
  }
  modbus_close(ctx);
  modbus_free(ctx);
  std::sort(times.begin(), times.end());
  // Request 8 bytes + reply 25 bytes + two 3.5-character gaps = 40 characters of 10 bits.
  const double line_time = 40.0 * 10.0 / 115200.0;  // 3.47 ms
  EXPECT_GE(times[7], line_time);
  EXPECT_LT(times[7], line_time + 0.02);
}

TEST(ModbusServer, StopReturnsPromptlyWithClientsConnected) {
  VirtualClock clock(1000.0);
  SimAxis sample(axis_config("sample", 1), clock);
  auto server = std::make_unique<ModbusServer>(clock);
  const int port = server->add_tcp({&sample});
  server->add_rtu(sample);
  TcpClient client(port);
  std::uint16_t words[2];
  ASSERT_EQ(modbus_read_registers(client.ctx, 0, 2, words), 2);
  const auto start = std::chrono::steady_clock::now();
  server->stop();
  const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  EXPECT_LT(took, 0.5);
  EXPECT_EQ(modbus_read_registers(client.ctx, 0, 2, words), -1);  // the server closed it
  server.reset();
}
