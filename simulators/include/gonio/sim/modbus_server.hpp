// Modbus servers for simulated axes (docs/devices/): Modbus TCP with one unit id per axis
// (several concurrent clients), and Modbus RTU on a pty with one or more slaves on the line (a
// multi-drop bus: the frames are read here, so a request for another unit leaves the line in
// step, and a unit no axis has stays silent, as on a real bus). Requests are decoded here and act
// on each axis's family registers (SimAxis: the function codes, the registers a request may
// carry and the exception codes of its profile); replies are framed here too, so scripted faults
// can corrupt them.
//
// Per request, FaultScript::on_event(FaultSite::modbus, unit) decides:
//   modbus.timeout   the request is swallowed (not executed, no reply)
//   modbus.crc       executed, the reply carries a wrong CRC (RTU) or a wrong transaction id (TCP)
//   modbus.exception not executed, exception reply with the scripted code
//   modbus.drop      TCP: not executed, the connection is closed; RTU: like a timeout
//   modbus.lost_reply executed, no reply
// A TCP request for a unit no axis has gets exception 0x0B (gateway target failed to respond).
// Reply time: RTU the characters of request and reply at the line's baud (start, data, parity
// and stop bits) plus the 3.5-character frame gap each; TCP a fixed latency; both in rig
// seconds, so scaled by time_scale. An RTU line answers only a master whose port is set to the
// line's baud and stop bits (a pty carries those two of the line settings, not parity or data
// bits): a mismatched master hears nothing, as on a real line. Each listener runs its own thread;
// stop() returns within about 50 ms.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <string>
#include <thread>
#include <vector>

#include "gonio/sim/axis_model.hpp"
#include "gonio/sim/clock.hpp"
#include "gonio/sim/faults.hpp"

namespace gonio::sim {

struct ModbusServerOptions {
  double tcp_latency = 100e-6;  // rig seconds per TCP reply
  int rtu_baud = 115200;        // default byte timing of RTU lines
};

// An RTU line's settings (the rig file's [[axis]] baud, parity, data_bits, stop_bits).
struct RtuLineSettings {
  int baud = 0;  // 0: ModbusServerOptions::rtu_baud
  char parity = 'N';
  int data_bits = 8;
  int stop_bits = 1;
};

struct ModbusEndpoint {
  std::string kind;     // "modbus-tcp" or "modbus-rtu"
  std::string address;  // tcp: "host:port"; rtu: the slave pty path a client opens
  int port = 0;         // tcp only
  int baud = 0;         // rtu only
  std::vector<int> units;
};

struct ModbusServerStats {
  std::uint64_t requests = 0;    // frames received
  std::uint64_t replies = 0;     // normal replies sent
  std::uint64_t exceptions = 0;  // exception replies sent (register logic, unknown unit, scripted)
  std::uint64_t faults = 0;      // scripted faults applied
  std::uint64_t connections = 0; // TCP connections accepted
  std::uint64_t bad_frames = 0;  // RTU: frames with a bad CRC or cut short, dropped
  std::uint64_t unheard = 0;     // RTU: frames from a master at another baud or stop bits
};

class ModbusServer {
 public:
  // `faults` may be null (no scripted faults); clock, faults and every axis must outlive the server.
  explicit ModbusServer(const VirtualClock& clock, FaultScript* faults = nullptr,
                        ModbusServerOptions options = {});
  ~ModbusServer();  // stop()
  ModbusServer(const ModbusServer&) = delete;
  ModbusServer& operator=(const ModbusServer&) = delete;

  // Listens on host:port (port 0 picks a free one) for the given axes, distinct unit ids, and
  // serves at once. Returns the bound port. Throws std::runtime_error saying what failed.
  int add_tcp(const std::vector<SimAxis*>& axes, const std::string& host = "127.0.0.1",
              int port = 0);

  // Creates a pty and serves `axis` as the only RTU slave on it, 8N1 at `baud` (0: options'
  // rtu_baud). Returns the slave pty path a client opens (e.g. /dev/pts/7). Throws on failure.
  std::string add_rtu(SimAxis& axis, int baud = 0);
  // A pty line with these axes on it (distinct unit ids), at the line's settings.
  std::string add_rtu_line(const std::vector<SimAxis*>& axes, const RtuLineSettings& line);

  // Stops every listener thread and closes every socket and pty; idempotent.
  void stop();

  std::vector<ModbusEndpoint> endpoints() const;
  ModbusServerStats stats() const;

  struct Listener;  // one thread, one libmodbus context (defined in modbus_server.cpp)

 private:
  const VirtualClock& clock_;
  FaultScript* faults_;
  ModbusServerOptions options_;
  mutable std::mutex mutex_;
  std::vector<std::unique_ptr<Listener>> listeners_;
  std::atomic<bool> stopping_{false};
};

}  // namespace gonio::sim
