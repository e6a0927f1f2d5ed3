// One Modbus link (a TCP connection or an RTU serial line) shared by several axes by unit id.
// One request at a time on a link (mutex); bounded retries with exponential backoff on timeouts,
// CRC errors and garbled replies; reconnect after a dropped connection; per-link I/O statistics;
// rate-limited logs through an injected sink. Every libmodbus error is translated once, in
// link.cpp, where the call is made (translate_modbus_error).
#pragma once

#include <array>
#include <chrono>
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
  LogSink log;                                      // may be empty: no logs
  std::chrono::milliseconds log_window{10000};      // repeats inside it are collapsed

  std::string validate() const;  // empty when valid
};

// A snapshot of a link's I/O counters. Latency is per wire attempt, successful or not.
struct LinkStats {
  static constexpr std::size_t kErrorKinds = 9;  // ErrorKind values
  // Upper bounds of the latency buckets, microseconds; the last bucket is everything above.
  static constexpr std::array<double, 13> kBucketUpperMicros = {
      50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000, 500000, 1000000};

  std::uint64_t requests = 0;     // calls of read/write by the axes
  std::uint64_t attempts = 0;     // transactions put on the wire (requests + retries)
  std::uint64_t failures = 0;     // requests that failed after all retries
  std::uint64_t retries = 0;
  std::uint64_t reconnects = 0;   // successful reconnections after a drop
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

  LinkStats stats() const;  // snapshot
  void reset_stats();
  const std::string& name() const { return name_; }  // "tcp 127.0.0.1:15020", "rtu /dev/pts/3"
  const LinkOptions& options() const { return options_; }

 private:
  struct Impl;
  ModbusLink(std::unique_ptr<Impl> impl, std::string name, LinkOptions options);

  enum class Op { read, write_one, write_many };
  Status transact(int unit, Op op, std::uint16_t address, std::uint16_t count,
                  std::uint16_t* read_into, const std::uint16_t* write_from);
  Status connect_locked();
  void record_attempt(const ErrorKind* failed, double micros);

  std::unique_ptr<Impl> impl_;
  std::string name_;
  LinkOptions options_;
  mutable std::mutex mutex_;       // one request at a time on the wire; guards impl_
  mutable std::mutex stats_mutex_;  // separate, so a snapshot never waits for a slow request
  LinkStats stats_;
  RateLimitedLog log_;
};

}  // namespace gonio::drivers::modbus
