// Modbus servers for simulated axes (docs/register-map.md): Modbus TCP with one unit id per axis
// (several concurrent clients), and Modbus RTU with one slave per pty (hardware-notes.md: a
// libmodbus RTU server loses frame sync on a multi-drop line). Requests are decoded here and act
// on the SimAxis registers; replies are framed here too, so scripted faults can corrupt them.
//
// Per request, FaultScript::on_event(FaultSite::modbus, unit) decides:
//   modbus.timeout   the request is swallowed (not executed, no reply)
//   modbus.crc       executed, the reply carries a wrong CRC (RTU) or a wrong transaction id (TCP)
//   modbus.exception not executed, exception reply with the scripted code
//   modbus.drop      TCP: not executed, the connection is closed; RTU: like a timeout
// A TCP request for a unit no axis has gets exception 0x0B (gateway target failed to respond).
// Reply time: RTU the bytes of request and reply at the line's baud (10 bits a byte) plus the
// 3.5-character frame gap; TCP a fixed latency; both in rig seconds, so scaled by time_scale.
// Each listener runs its own thread; stop() returns within about 50 ms.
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
