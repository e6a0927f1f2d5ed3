// A small in-test Modbus server (libmodbus) with a minimal axis model per unit and scripted
// faults on the next requests: no reply, a corrupted reply, an exception, a dropped connection.
// TCP on 127.0.0.1 (port picked by the kernel) or RTU on the master side of a pty pair whose
// slave path the driver opens. One thread; stopped and joined by the destructor.
#pragma once

#include <atomic>
#include <cstdint>
#include <deque>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace gonio::test {

enum class ServerFault { timeout, corrupt, exception, drop };

struct ScriptedFault {
  ServerFault kind;
  int code = 4;  // Modbus exception code for `exception`
};

class TestModbusServer {
 public:
  static std::unique_ptr<TestModbusServer> tcp(std::vector<int> units);
  static std::unique_ptr<TestModbusServer> rtu(int unit);  // one slave on a fresh pty pair
  ~TestModbusServer();

  int port() const { return port_; }                 // TCP
  const std::string& device() const { return device_; }  // RTU: the pty slave path

  // The next requests (any unit) meet these faults, in order.
  void push_faults(std::vector<ScriptedFault> faults);
  // The next move of `unit` stalls: stall and fault-latched bits, the axis stops short.
  void stall_next_move(int unit);
  // Power-cycle `unit`: position 0, not homed, rebooted bit set.
  void reboot(int unit);
  int ticks_per_move = 2;  // reads of a unit before a move or homing completes

  std::uint16_t reg(int unit, int address);
  void set_reg(int unit, int address, std::uint16_t value);
  std::int32_t reg32(int unit, int address);  // high word first
  std::uint64_t requests() const { return requests_.load(); }
  std::uint64_t connections() const { return connections_.load(); }
  std::vector<std::pair<int, std::int32_t>> move_log();  // (unit, target) at every CONTROL = 1

 private:
  TestModbusServer() = default;
  struct Unit;
  static std::unique_ptr<Unit> make_unit();
  void run();
  void handle(const std::uint8_t* query, int length);
  void apply_control(Unit& unit, int unit_id, std::uint16_t code);
  void tick(Unit& unit);

  bool is_tcp_ = true;
  void* ctx_ = nullptr;  // modbus_t*
  int listen_fd_ = -1, client_fd_ = -1;
  int master_fd_ = -1, slave_keep_fd_ = -1;
  int port_ = 0;
  std::string device_;
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> requests_{0}, connections_{0};
  std::thread thread_;
  std::mutex mutex_;
  std::map<int, std::unique_ptr<Unit>> units_;
  std::deque<ScriptedFault> faults_;
  std::vector<std::pair<int, std::int32_t>> move_log_;
};

}  // namespace gonio::test
