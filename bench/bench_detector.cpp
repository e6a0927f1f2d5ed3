// Detector reads per second through ScpiDetector over each transport against the simulated
// detector (integration 1 us, so the wire and the driver dominate). Run from the build dir:
//   LD_PRELOAD=$PWD/tests/support/libgonio_pty_shim.so:libumockdev-preload.so.0 bench/bench_detector
// The pty case needs the shim, the USBTMC case umockdev; each is skipped without it. The shim
// must come first: umockdev's preload calls libc directly, past any later preload.
#include <benchmark/benchmark.h>

#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>
#include <string>
#include <unistd.h>

#include "gonio/drivers/scpi_detector.hpp"
#include "gonio/drivers/serial_transport.hpp"
#include "gonio/drivers/tcp_transport.hpp"
#include "gonio/drivers/usbtmc_transport.hpp"
#include "gonio/sim/detector.hpp"
#if __has_include("usbtmc_device.hpp")
#include "usbtmc_device.hpp"
#define GONIO_BENCH_USBTMC 1
#endif

namespace {

using gonio::drivers::ScpiDetector;
using gonio::sim::SimDetector;

struct Rig {
  gonio::sim::VirtualClock clock{1.0};
  gonio::sim::FaultScript faults;
  SimDetector sim;
  Rig() : sim(config(), clock, faults, [] { return 1e-7; }, nullptr, 1) {}
  static gonio::sim::SimDetectorConfig config() {
    gonio::sim::SimDetectorConfig c;
    c.full_scale = {2e-9, 2e-8, 2e-7, 2e-6, 2e-5, 2e-4, 2e-3};
    c.range_settle = 0.0;
    c.read_noise = 5e-13;
    return c;
  }
};

void read_loop(benchmark::State& state, std::unique_ptr<gonio::drivers::LineTransport> transport) {
  gonio::drivers::ScpiDetectorOptions options;
  options.identity_prefix = "GONIO,PD-300";
  options.range_settle = 0.0;
  ScpiDetector detector(std::move(transport), options);
  auto info = detector.configure();
  if (!info.ok()) {
    state.SkipWithError(("configure: " + info.error().describe()).c_str());
    return;
  }
  if (!detector.set_integration(1e-6).ok() || !detector.set_range(2).ok()) {
    state.SkipWithError("detector setup failed");
    return;
  }
  for (auto _ : state) {
    auto reading = detector.read();
    if (!reading.ok()) {
      state.SkipWithError(reading.error().describe().c_str());
      return;
    }
    benchmark::DoNotOptimize(reading->value);
  }
  state.counters["reads_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}

void BM_NoWire(benchmark::State& state) {  // the instrument model alone: the floor
  Rig rig;
  rig.sim.handle("CONF:INT 1e-6");
  for (auto _ : state) benchmark::DoNotOptimize(rig.sim.handle("READ?"));
  state.counters["reads_per_s"] =
      benchmark::Counter(static_cast<double>(state.iterations()), benchmark::Counter::kIsRate);
}

void BM_Tcp(benchmark::State& state) {
  Rig rig;
  gonio::sim::DetectorTcpServer server(rig.sim);
  const int port = server.start("127.0.0.1", 0);
  read_loop(state, std::make_unique<gonio::drivers::TcpTransport>(
                       gonio::drivers::TcpTransportOptions{"127.0.0.1", port, 1.0, "\n"}));
}

void BM_Pty(benchmark::State& state) {
  const char* preload = std::getenv("LD_PRELOAD");
  if (preload == nullptr || std::strstr(preload, "gonio_pty_shim") == nullptr) {
    state.SkipWithError("needs LD_PRELOAD=.../libgonio_pty_shim.so");
    return;
  }
  Rig rig;
  gonio::sim::DetectorPtyServer server(rig.sim);
  const std::string path = server.start();
  read_loop(state, std::make_unique<gonio::drivers::SerialTransport>(
                       gonio::drivers::SerialTransportOptions{path, 115200, "\n", 1.0}));
}

void BM_Usbtmc(benchmark::State& state) {
#ifdef GONIO_BENCH_USBTMC
  if (!gonio::test::in_umockdev()) {
    state.SkipWithError("needs umockdev-wrapper");
    return;
  }
  Rig rig;
  gonio::test::UsbtmcSimDevice device(rig.sim);
  gonio::drivers::UsbtmcTransportOptions options;
  options.vendor_id = 0x1209;
  options.product_id = 0x0001;
  read_loop(state, std::make_unique<gonio::drivers::UsbtmcTransport>(options));
#else
  state.SkipWithError("built without tests/support (umockdev)");
#endif
}

}  // namespace

BENCHMARK(BM_NoWire)->UseRealTime()->MinTime(0.5);
BENCHMARK(BM_Tcp)->UseRealTime()->MinTime(1.0);
BENCHMARK(BM_Pty)->UseRealTime()->MinTime(1.0);
BENCHMARK(BM_Usbtmc)->UseRealTime()->MinTime(1.0);
BENCHMARK_MAIN();
