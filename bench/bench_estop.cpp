// Emergency-stop latency at the driver level (issue 12): from the call of
// ModbusAxis::emergency_stop to the stop's write arriving at the controller (the in-test Modbus
// server's own arrival time), while another thread polls the same axis in a loop:
//  - healthy: the polls are answered;
//  - dropped: the poll in flight waits for a reply the server never sends (1 s response timeout,
//    retries with backoff behind it), the case the stop must not wait for.
// TCP on loopback and RTU on a pty (no baud timing: a real 115200 line adds ~1 ms a frame).
// Median and max over the repeats, printed as bench_perf's rows. Usage: bench_estop [--repeats N]
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <numbers>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "gonio/drivers/modbus_axis.hpp"
#include "gonio/protocol/profile_file.hpp"
#include "test_server.hpp"

namespace {

namespace gm = gonio::drivers::modbus;
using gonio::test::Arrival;
using gonio::test::ServerFault;
using gonio::test::TestModbusServer;
using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

struct Row {
  std::string what, figure, aim, verdict;
};
std::vector<Row> rows;

std::string format(const char* fmt, double a, double b = 0, double c = 0) {
  char buffer[256];
  std::snprintf(buffer, sizeof buffer, fmt, a, b, c);
  return buffer;
}

gonio::drivers::AxisSettings settings() {
  constexpr double deg = std::numbers::pi / 180.0;
  gonio::drivers::AxisSettings s;
  s.speed = 30 * deg;
  s.acceleration = 60 * deg;
  s.soft_min = -185 * deg;
  s.soft_max = 185 * deg;
  s.in_position_window = 0.005 * deg;
  return s;
}

// Stop latencies in milliseconds, one per repeat; empty with `failure` set when a stop failed.
std::vector<double> measure(bool rtu, bool dropped, int repeats, std::string& failure) {
  auto server = rtu ? TestModbusServer::rtu(1) : TestModbusServer::tcp({1});
  gm::LinkOptions o;
  o.response_timeout = 1000ms;
  o.backoff_initial = 100ms;
  o.backoff_max = 100ms;
  auto link = rtu ? gm::ModbusLink::rtu({server->device(), 115200, 'N', 8, 1}, o)
                  : gm::ModbusLink::tcp({"127.0.0.1", server->port()}, o);
  if (!link) throw std::runtime_error(link.error().describe());
  gm::ModbusAxis axis(*link, 1, *gonio::protocol::builtin_profile("gonio-default"));
  if (auto st = axis.configure(settings()); !st) throw std::runtime_error(st.error().describe());

  std::atomic<bool> done{false};
  std::thread poller([&] {
    while (!done) (void)axis.poll();
  });
  std::vector<double> ms;
  for (int k = 0; k < repeats && failure.empty(); ++k) {
    const std::size_t before = server->arrivals().size();
    const std::uint64_t fired = server->faults_fired();
    if (dropped) server->push_faults({{ServerFault::timeout, 0, 3}});
    // A few polls first (healthy), or the one whose reply is dropped: then the stop.
    const bool ready = server->wait_for([&](const std::vector<Arrival>& a) {
      return dropped ? server->faults_fired() > fired : a.size() >= before + 3;
    });
    if (!ready) {
      failure = "the polls did not reach the server";
      break;
    }
    const auto t0 = Clock::now();
    const auto st = axis.emergency_stop();
    if (!st) {
      failure = st.error().describe();
      break;
    }
    const auto arrivals = server->arrivals();
    for (std::size_t i = before; i < arrivals.size(); ++i) {
      const Arrival& a = arrivals[i];
      if (a.function == 6 && a.address == 0 && a.value == 5) {
        ms.push_back(std::chrono::duration<double, std::milli>(a.at - t0).count());
        break;
      }
    }
    axis.release_emergency_stop();
  }
  done = true;
  poller.join();
  return ms;
}

void add_rows(bool rtu, bool dropped, int repeats) {
  const std::string what =
      std::string("estop latency, ") + (rtu ? "RTU (pty)" : "TCP (loopback)") +
      (dropped ? ", in-flight poll's reply dropped" : ", healthy link, polls running");
  std::string failure;
  std::vector<double> ms;
  try {
    ms = measure(rtu, dropped, repeats, failure);
  } catch (const std::exception& e) {
    failure = e.what();
  }
  if (!failure.empty() || ms.empty()) {
    rows.push_back({what, "n/a: " + (failure.empty() ? std::string("no stop arrived") : failure),
                    "<= 50 ms", "MISS"});
    return;
  }
  std::sort(ms.begin(), ms.end());
  const double median = ms[ms.size() / 2], max = ms.back();
  rows.push_back({what,
                  format("median %.3f ms, max %.3f ms", median, max) + " (" +
                      std::to_string(ms.size()) + " stops, call to arrival at the server)",
                  "<= 50 ms", max <= 50.0 ? "PASS" : "MISS"});
}

}  // namespace

int main(int argc, char** argv) {
  int repeats = 50;
  for (int k = 1; k < argc; ++k) {
    const std::string a = argv[k];
    if (a == "--repeats" && k + 1 < argc) {
      repeats = std::atoi(argv[++k]);
      if (repeats < 1) {
        std::fprintf(stderr, "bench_estop: --repeats wants a positive count\n");
        return 2;
      }
    } else {
      std::fprintf(stderr, "usage: bench_estop [--repeats N]   (default 50 stops per row)\n");
      return 2;
    }
  }
  const auto start = Clock::now();
  for (bool rtu : {false, true})
    for (bool dropped : {false, true}) add_rows(rtu, dropped, repeats);

  std::size_t w0 = 4, w1 = 6, w2 = 3;
  for (const Row& r : rows) {
    w0 = std::max(w0, r.what.size());
    w1 = std::max(w1, r.figure.size());
    w2 = std::max(w2, r.aim.size());
  }
  std::printf("%-*s | %-*s | %-*s | %s\n", static_cast<int>(w0), "what", static_cast<int>(w1),
              "figure", static_cast<int>(w2), "aim", "verdict");
  std::printf("%s\n", std::string(w0 + w1 + w2 + 14, '-').c_str());
  for (const Row& r : rows)
    std::printf("%-*s | %-*s | %-*s | %s\n", static_cast<int>(w0), r.what.c_str(),
                static_cast<int>(w1), r.figure.c_str(), static_cast<int>(w2), r.aim.c_str(),
                r.verdict.c_str());
  std::printf("\nreport time %.1f s\n",
              std::chrono::duration<double>(Clock::now() - start).count());
  return 0;
}
