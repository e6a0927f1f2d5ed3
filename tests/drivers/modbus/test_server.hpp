// A small in-test Modbus server (libmodbus) with a minimal axis model per unit and scripted
// faults on the next requests: no reply, a late reply, a corrupted reply, an exception, a dropped
// connection. It logs when each request arrived (for the emergency-stop tests) and counts frames
// it could not parse. TCP on 127.0.0.1 (port picked by the kernel) or RTU on the master side of a
// pty pair whose slave path the driver opens. One thread; stopped and joined by the destructor.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <utility>
#include <vector>

namespace gonio::test {

// timeout: no reply. late: no reply now; it is sent (with the request's own transaction id)
// right before the reply to the next request, as a slow controller would.
enum class ServerFault { timeout, corrupt, exception, drop, late };

struct ScriptedFault {
  ServerFault kind;
  int code = 4;      // Modbus exception code for `exception`
  int function = 0;  // 0: the next request; 3, 6 or 16: the next request of that function
};

// One request as the server received it. value: the register written (06), the first one
// written (16) or the count read (03).
struct Arrival {
  std::chrono::steady_clock::time_point at;
  int unit = 0, function = 0, address = 0, value = 0;
};

class TestModbusServer {
 public:
  static std::unique_ptr<TestModbusServer> tcp(std::vector<int> units);
  static std::unique_ptr<TestModbusServer> rtu(int unit);  // one slave on a fresh pty pair
  ~TestModbusServer();

  int port() const { return port_; }                 // TCP
  const std::string& device() const { return device_; }  // RTU: the pty slave path

  // The next requests (any unit) meet these faults, in order (a fault with a function waits for
  // a request of that function).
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

  std::vector<Arrival> arrivals();
  // Waits until `done(arrivals)` holds, at most `timeout`; false if it never did.
  bool wait_for(const std::function<bool(const std::vector<Arrival>&)>& done,
                std::chrono::milliseconds timeout = std::chrono::seconds(10));
  std::uint64_t bad_frames() const { return bad_frames_.load(); }  // RTU: frames that failed to parse
  std::uint64_t faults_fired() const { return faults_fired_.load(); }  // wait_for may test it

  // TCP: close the listening socket and the connection (connects are refused), then listen again
  // on the same port. Both return once the server thread has done it.
  void pause_listening();
  void resume_listening();

 private:
  TestModbusServer() = default;
  struct Unit;
  static std::unique_ptr<Unit> make_unit();
  void run();
  void handle(const std::uint8_t* query, int length);
  void reply_normally(Unit& unit, int unit_id, const std::uint8_t* query, int length);
  void run_listen_command();
  void apply_control(Unit& unit, int unit_id, std::uint16_t code);
  void tick(Unit& unit);

  bool is_tcp_ = true;
  void* ctx_ = nullptr;  // modbus_t*
  int listen_fd_ = -1, client_fd_ = -1;
  int master_fd_ = -1, slave_keep_fd_ = -1;
  int port_ = 0;
  std::string device_;
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> requests_{0}, connections_{0}, bad_frames_{0}, faults_fired_{0};
  std::thread thread_;
  std::mutex mutex_;
  std::map<int, std::unique_ptr<Unit>> units_;
  std::deque<ScriptedFault> faults_;
  std::vector<std::pair<int, std::int32_t>> move_log_;
  std::vector<Arrival> arrivals_;
  std::condition_variable changed_;  // an arrival, or a listen command done
  std::optional<std::vector<std::uint8_t>> late_;  // the query whose reply comes late
  int listen_command_ = 0;  // 1 pause, 2 resume; the server thread sets it back to 0
};

}  // namespace gonio::test
