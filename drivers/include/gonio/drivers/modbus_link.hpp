// One Modbus link (a TCP connection or an RTU serial line) shared by several axes by unit id.
// One attempt at a time on the wire (the wire lock, never held across a sleep); bounded retries
// with exponential backoff on timeouts, CRC errors and garbled replies, waited out off the wire;
// reconnect after a dropped connection; per-link I/O statistics; rate-limited logs through an
// injected sink. Every libmodbus error is translated once, in link.cpp, where the call is made
// (translate_modbus_error).
//
// The emergency path: an urgent request (write_register_urgent) makes every normal request yield
// (their retries, backoffs and reconnects wait until it is done) and abandon a wait for a reply
// whose first byte has not arrived, or a connect in progress; it takes the wire next. It waits at
// most for a frame already on the wire. Requests go out as raw frames (modbus_frame.hpp) and
// replies are matched to them (TCP: transaction id; RTU: unit, function and echo), so a late
// reply to an abandoned request is discarded, never taken for a later one. A per-unit write hold
// (hold_writes) refuses every write to that unit but the urgent ones, checked under the wire lock
// right before the frame would go out.
#pragma once

#include <optional>

#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <memory>
#include <mutex>
#include <span>
#include <string>
#include <vector>

#include "gonio/drivers/modbus_log.hpp"
#include "gonio/drivers/result.hpp"

namespace gonio::drivers::modbus {

// libmodbus error (errno value, including its MODBUS_ENOBASE codes) -> DeviceError, keeping errno
// (or, for an exception reply, the Modbus exception code) and modbus_strerror's text.
//   exception replies 01..11 -> exception (retryable only for 05 acknowledge and 06 busy)
//   ETIMEDOUT -> timeout; EMBBADCRC -> crc (both retryable)
//   EMBBADDATA, EMBBADEXC, EMBUNKEXC -> protocol (retryable: a garbled frame); EMBMDATA -> protocol
//   (fatal: the request itself is too large)
//   ECONNRESET, EPIPE, ECONNREFUSED, ECONNABORTED, ENOTCONN, EBADF, EIO, ENXIO -> disconnected
//   (retryable by reconnecting); anything else -> io (fatal)
DeviceError translate_modbus_error(int errnum, const std::string& what);

struct TcpEndpoint {
  std::string host = "127.0.0.1";
  int port = 502;
};

struct RtuEndpoint {
  std::string device;  // e.g. /dev/ttyUSB0, or a pty
  int baud = 115200;
  char parity = 'N';   // N, E or O
  int data_bits = 8;
  int stop_bits = 1;
};

struct LinkOptions {
  std::chrono::milliseconds response_timeout{200};  // per attempt
  int max_retries = 3;                              // extra attempts on timeout/crc/protocol
  std::chrono::milliseconds backoff_initial{2};     // wait before the first retry, then doubled
  double backoff_factor = 2.0;
  std::chrono::milliseconds backoff_max{100};
  int max_reconnects = 2;                           // reconnect attempts per request
  // Urgent requests (the emergency stop's write): attempts made back to back, never sleeping, on
  // a timeout, a garbled reply or a dropped connection; each waits urgent_response_timeout at most
  // (on RTU at least twice the request's and reply's line time at the baud, plus the gaps). A
  // controller answers a register write in a few milliseconds: a lost frame is sent again after
  // 25 ms, not after the 200 ms a poll may wait, so one lost frame costs the stop 25 ms.
  int urgent_attempts = 4;
  std::chrono::milliseconds urgent_response_timeout{25};
  // On a link that is down an urgent request tries one connect this long, then fails at once.
  std::chrono::milliseconds urgent_connect_timeout{100};
  // RTU: the silence that ends a frame and must pass before the next one; empty: 3.5 characters,
  // and 1.75 ms above 19200 baud (Modbus over serial line v1.02, 2.5.1.1). Some devices want more.
  std::optional<std::chrono::microseconds> rtu_frame_gap;
  LogSink log;                                      // may be empty: no logs
  std::chrono::milliseconds log_window{10000};      // repeats inside it are collapsed

  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// A snapshot of a link's I/O counters. Latency is per wire attempt, successful or not.
struct LinkStats {
  static constexpr std::size_t kErrorKinds = 9;  // ErrorKind values
  // Upper bounds of the latency buckets, microseconds; the last bucket is everything above.
  static constexpr std::array<double, 13> kBucketUpperMicros = {
      50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000, 500000, 1000000};

  std::uint64_t requests = 0;     // calls of read/write by the axes
  std::uint64_t attempts = 0;     // transactions put on the wire (requests + retries + pre-empted)
  std::uint64_t failures = 0;     // requests that failed after all retries
  std::uint64_t retries = 0;
  std::uint64_t reconnects = 0;   // successful reconnections after a drop
  std::uint64_t connects = 0;     // connect attempts begun (the first, reconnects, urgent ones)
  std::uint64_t urgent = 0;       // urgent requests (emergency stops), counted in requests too
  // Attempts (and connects) of normal requests abandoned to let an urgent request go first:
  // counted in attempts, not in retries; the request went out again after the urgent one.
  std::uint64_t preempted = 0;
  std::array<std::uint64_t, kErrorKinds> errors{};  // failed attempts by ErrorKind
  std::array<std::uint64_t, kBucketUpperMicros.size() + 1> latency{};  // attempts per bucket
  double latency_max_micros = 0.0;
  double latency_sum_micros = 0.0;

  std::uint64_t errors_of(ErrorKind kind) const { return errors[static_cast<std::size_t>(kind)]; }
  // The bucket upper bound below which `fraction` of the attempts fell (inf for the last bucket).
  double latency_quantile_upper_micros(double fraction) const;
  std::string summary() const;  // one line for logs and reports
};

class ModbusLink {
 public:
  // Create a link; nothing is connected until connect() or the first request.
  static Result<std::shared_ptr<ModbusLink>> tcp(const TcpEndpoint& endpoint, LinkOptions options);
  static Result<std::shared_ptr<ModbusLink>> rtu(const RtuEndpoint& endpoint, LinkOptions options);
  ~ModbusLink();
  ModbusLink(const ModbusLink&) = delete;
  ModbusLink& operator=(const ModbusLink&) = delete;

  Status connect();  // (re)connects now; requests also connect on demand
  void close();
  bool connected() const;

  // Function 03. The reply holds `count` registers.
  Result<std::vector<std::uint16_t>> read_registers(int unit, std::uint16_t address,
                                                    std::uint16_t count);
  // Function 06.
  Status write_register(int unit, std::uint16_t address, std::uint16_t value);
  // Function 16.
  Status write_registers(int unit, std::uint16_t address, std::span<const std::uint16_t> values);

  // Function 06 as an urgent request (see the top of this file): at most
  // options().urgent_attempts attempts, none after an exception reply; on a link that is down,
  // one connect of urgent_connect_timeout. Ok only when the device's reply confirmed the write.
  Status write_register_urgent(int unit, std::uint16_t address, std::uint16_t value);

  // While a unit is held every write to it except an urgent one is refused (ErrorKind::
  // device_fault, nothing sent); reads stay allowed. Set before an emergency stop's write, so
  // that no write queued behind it (a move, a backlash leg) can follow it.
  void hold_writes(int unit);
  void release_writes(int unit);
  bool writes_held(int unit) const;

  LinkStats stats() const;  // snapshot
  void reset_stats();
  const std::string& name() const { return name_; }  // "tcp 127.0.0.1:15020", "rtu /dev/pts/3"
  const LinkOptions& options() const { return options_; }

 private:
  struct Impl;
  struct Request;
  enum class AttemptEnd { done, preempted, held };
  ModbusLink(std::unique_ptr<Impl> impl, std::string name, LinkOptions options);

  Status check_request(const Request& request) const;
  Status transact(Request& request);         // normal: yields, retries, backs off, reconnects
  Status transact_urgent(Request& request);  // urgent: pre-empts, bounded, never sleeps
  std::chrono::milliseconds urgent_timeout(std::size_t request_bytes) const;
  // With the wire lock held. One frame out and its reply in; a normal request's wait for the
  // reply's first byte ends (preempted) when an urgent request comes, as does a connect with
  // `abandonable`.
  Status attempt_locked(Request& request, AttemptEnd& end);
  Status connect_locked(std::chrono::milliseconds timeout, bool abandonable, bool& preempted);
  Status connect_tcp_locked(std::chrono::milliseconds timeout, bool abandonable, bool& preempted);
  void drop_locked();
  std::unique_lock<std::mutex> lock_wire();  // RTU: also waits for the line's silent interval
  void wait_for_no_urgent();
  bool urgent_pending() const { return urgent_pending_.load() > 0; }
  void note_preempted(const Request& request);
  DeviceError held_refusal(const Request& request) const;
  void record_attempt(const ErrorKind* failed, double micros);
  Status fail(const Request& request, DeviceError error);

  std::unique_ptr<Impl> impl_;  // libmodbus context and wire state: guarded by wire_mutex_
  std::string name_;
  LinkOptions options_;
  std::mutex wire_mutex_;        // one attempt or connect on the wire at a time
  std::mutex gate_mutex_;        // guards changes of urgent_pending_ and urgent_done_
  std::condition_variable gate_cv_;
  std::atomic<int> urgent_pending_{0};  // urgent requests waiting for or on the wire
  std::uint64_t urgent_done_ = 0;       // urgent requests finished: a backoff under way ends
  std::array<std::atomic<bool>, 256> held_{};  // per unit id: writes refused (hold_writes)
  std::atomic<bool> connected_{false};
  mutable std::mutex stats_mutex_;  // separate, so a snapshot never waits for a slow request
  LinkStats stats_;
  RateLimitedLog log_;
};

}  // namespace gonio::drivers::modbus
