// Driver benchmarks (Google Benchmark).
//
// Modbus part: the overhead of a status poll through ModbusAxis::poll (link mutex, retry loop,
// statistics, decode) against a raw libmodbus modbus_read_registers of the same registers
// (STATUS..POSITION, addresses 1-5), both on loopback TCP to one in-process libmodbus server
// thread. The ratio benchmark interleaves the two, one sample each per round, and reports the
// medians and their ratio as counters.
#include <benchmark/benchmark.h>
#include <modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <numbers>
#include <stdexcept>
#include <thread>
#include <vector>

#include "gonio/drivers/modbus_axis.hpp"
#include "gonio/protocol/profile_file.hpp"

namespace modbus_bench {

// A libmodbus TCP server with the gonio-default table, serving any number of connections.
class LoopbackServer {
 public:
  LoopbackServer() {
    ctx_ = modbus_new_tcp("127.0.0.1", 0);
    listen_fd_ = modbus_tcp_listen(ctx_, 4);
    if (listen_fd_ < 0) throw std::runtime_error("modbus_tcp_listen failed");
    sockaddr_in addr{};
    socklen_t len = sizeof addr;
    getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&addr), &len);
    port_ = ntohs(addr.sin_port);
    map_ = modbus_mapping_new(0, 0, 105, 0);
    const char* ident = "GOAX-100";
    for (int i = 0; i < 4; ++i) {
      map_->tab_registers[100 + i] = static_cast<std::uint16_t>((ident[2 * i] << 8) | ident[2 * i + 1]);
    }
    map_->tab_registers[1] = 0x6;  // in position, homed
    map_->tab_registers[5] = 1234;
    thread_ = std::thread([this] { run(); });
  }
  ~LoopbackServer() {
    stop_ = true;
    thread_.join();
    for (int fd : clients_) ::close(fd);
    ::close(listen_fd_);
    modbus_set_socket(ctx_, -1);
    modbus_mapping_free(map_);
    modbus_free(ctx_);
  }
  int port() const { return port_; }

 private:
  void run() {
    std::uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
    while (!stop_) {
      std::vector<pollfd> fds{{listen_fd_, POLLIN, 0}};
      for (int fd : clients_) fds.push_back({fd, POLLIN, 0});
      if (::poll(fds.data(), fds.size(), 20) <= 0) continue;
      if (fds[0].revents & POLLIN) {
        const int fd = ::accept(listen_fd_, nullptr, nullptr);
        if (fd >= 0) clients_.push_back(fd);
      }
      for (std::size_t i = 1; i < fds.size(); ++i) {
        if (!(fds[i].revents & (POLLIN | POLLHUP))) continue;
        modbus_set_socket(ctx_, fds[i].fd);
        const int rc = modbus_receive(ctx_, query);
        if (rc > 0) {
          modbus_reply(ctx_, query, rc, map_);
        } else if (rc == -1) {
          ::close(fds[i].fd);
          clients_.erase(std::find(clients_.begin(), clients_.end(), fds[i].fd));
        }
      }
    }
  }
  modbus_t* ctx_ = nullptr;
  modbus_mapping_t* map_ = nullptr;
  int listen_fd_ = -1, port_ = 0;
  std::vector<int> clients_;
  std::atomic<bool> stop_{false};
  std::thread thread_;
};

struct Clients {
  explicit Clients(int port) {
    raw = modbus_new_tcp("127.0.0.1", port);
    if (modbus_connect(raw) != 0) throw std::runtime_error("raw connect failed");
    modbus_set_slave(raw, 1);
    link = *gonio::drivers::modbus::ModbusLink::tcp({"127.0.0.1", port}, {});
    axis = std::make_unique<gonio::drivers::modbus::ModbusAxis>(link, 1, *gonio::protocol::builtin_profile("gonio-default"));
    gonio::drivers::AxisSettings s;
    constexpr double deg = std::numbers::pi / 180.0;
    s.speed = 30 * deg;
    s.acceleration = 60 * deg;
    s.soft_min = -185 * deg;
    s.soft_max = 185 * deg;
    s.in_position_window = 0.005 * deg;
    if (!axis->configure(s).ok()) throw std::runtime_error("configure failed");
  }
  ~Clients() {
    modbus_close(raw);
    modbus_free(raw);
  }
  modbus_t* raw = nullptr;
  std::shared_ptr<gonio::drivers::modbus::ModbusLink> link;
  std::unique_ptr<gonio::drivers::modbus::ModbusAxis> axis;
};

void BM_ModbusRawRead(benchmark::State& state) {
  LoopbackServer server;
  Clients c(server.port());
  std::uint16_t regs[5];
  for (auto _ : state) {
    if (modbus_read_registers(c.raw, 1, 5, regs) != 5) state.SkipWithError("raw read failed");
    benchmark::DoNotOptimize(regs);
  }
}
BENCHMARK(BM_ModbusRawRead)->UseRealTime();

void BM_ModbusAxisPoll(benchmark::State& state) {
  LoopbackServer server;
  Clients c(server.port());
  for (auto _ : state) {
    auto r = c.axis->poll();
    if (!r.ok()) state.SkipWithError("poll failed");
    benchmark::DoNotOptimize(r);
  }
}
BENCHMARK(BM_ModbusAxisPoll)->UseRealTime();

// Median of many interleaved samples: drift of the machine hits both sides alike.
void BM_ModbusPollOverheadRatio(benchmark::State& state) {
  LoopbackServer server;
  Clients c(server.port());
  const int rounds = static_cast<int>(state.range(0));
  std::vector<double> raw_us, driver_us;
  std::uint16_t regs[5];
  for (auto _ : state) {
    raw_us.clear();
    driver_us.clear();
    for (int i = 0; i < rounds; ++i) {
      auto t0 = std::chrono::steady_clock::now();
      if (modbus_read_registers(c.raw, 1, 5, regs) != 5) state.SkipWithError("raw read failed");
      auto t1 = std::chrono::steady_clock::now();
      auto r = c.axis->poll();
      auto t2 = std::chrono::steady_clock::now();
      if (!r.ok()) state.SkipWithError("poll failed");
      raw_us.push_back(std::chrono::duration<double, std::micro>(t1 - t0).count());
      driver_us.push_back(std::chrono::duration<double, std::micro>(t2 - t1).count());
    }
  }
  auto median = [](std::vector<double>& v) {
    std::nth_element(v.begin(), v.begin() + static_cast<long>(v.size() / 2), v.end());
    return v[v.size() / 2];
  };
  const double raw = median(raw_us), driver = median(driver_us);
  state.counters["raw_median_us"] = raw;
  state.counters["driver_median_us"] = driver;
  state.counters["ratio"] = driver / raw;
}
BENCHMARK(BM_ModbusPollOverheadRatio)->Arg(20000)->Iterations(1)->UseRealTime()
    ->Unit(benchmark::kMillisecond);

}  // namespace modbus_bench

// Detector part: add its benchmarks above this line.

BENCHMARK_MAIN();
