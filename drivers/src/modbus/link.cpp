#include <modbus.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <limits>
#include <sstream>
#include <thread>

#include "gonio/drivers/modbus_link.hpp"

namespace gonio::drivers::modbus {

DeviceError translate_modbus_error(int errnum, const std::string& what) {
  DeviceError e;
  e.native_code = errnum;
  e.native_text = modbus_strerror(errnum);
  if (errnum >= EMBXILFUN && errnum <= EMBXGTAR) {
    e.kind = ErrorKind::exception;
    e.native_code = errnum - MODBUS_ENOBASE;  // the Modbus exception code itself
    // 05 acknowledge and 06 busy: the device may accept the same request later.
    e.retryable = errnum == EMBXACK || errnum == EMBXSBUSY;
    e.message = what + ": the device refused the request with Modbus exception " +
                std::to_string(e.native_code);
    return e;
  }
  switch (errnum) {
    case ETIMEDOUT:
      e.kind = ErrorKind::timeout;
      e.retryable = true;
      e.message = what + ": no reply in time; check the unit id, cabling and response timeout";
      return e;
    case EMBBADCRC:
      e.kind = ErrorKind::crc;
      e.retryable = true;
      e.message = what + ": reply with a bad CRC; check baud rate, parity and line noise";
      return e;
    case EMBBADDATA:
    case EMBBADEXC:
    case EMBUNKEXC:
      e.kind = ErrorKind::protocol;
      e.retryable = true;
      e.message = what + ": garbled or unexpected reply";
      return e;
    case EMBMDATA:
      e.kind = ErrorKind::protocol;
      e.retryable = false;
      e.message = what + ": request too large for one Modbus frame";
      return e;
    case ECONNRESET:
    case EPIPE:
    case ECONNREFUSED:
    case ECONNABORTED:
    case ENOTCONN:
    case EBADF:
    case EIO:
    case ENXIO:
      e.kind = ErrorKind::disconnected;
      e.retryable = true;
      e.message = what + ": the link is down; check that the controller is on and reachable";
      return e;
    default:
      e.kind = ErrorKind::io;
      e.retryable = false;
      e.message = what + ": I/O failure";
      return e;
  }
}

std::string LinkOptions::validate() const {
  if (response_timeout.count() <= 0) return "response_timeout must be positive";
  if (max_retries < 0 || max_retries > 20) return "max_retries must be 0..20";
  if (max_reconnects < 0 || max_reconnects > 20) return "max_reconnects must be 0..20";
  if (backoff_initial.count() < 0 || backoff_max < backoff_initial) {
    return "backoff_initial must be >= 0 and <= backoff_max";
  }
  if (!(backoff_factor >= 1.0)) return "backoff_factor must be >= 1";
  return {};
}

double LinkStats::latency_quantile_upper_micros(double fraction) const {
  std::uint64_t total = 0;
  for (auto c : latency) total += c;
  if (total == 0) return 0.0;
  const double wanted = fraction * static_cast<double>(total);
  std::uint64_t seen = 0;
  for (std::size_t i = 0; i < latency.size(); ++i) {
    seen += latency[i];
    if (static_cast<double>(seen) >= wanted) {
      return i < kBucketUpperMicros.size() ? kBucketUpperMicros[i]
                                           : std::numeric_limits<double>::infinity();
    }
  }
  return std::numeric_limits<double>::infinity();
}

std::string LinkStats::summary() const {
  std::ostringstream out;
  out << requests << " requests, " << attempts << " attempts, " << retries << " retries, "
      << failures << " failed, " << reconnects << " reconnects; errors:";
  bool any = false;
  for (std::size_t k = 0; k < errors.size(); ++k) {
    if (errors[k] == 0) continue;
    out << ' ' << to_string(static_cast<ErrorKind>(k)) << '=' << errors[k];
    any = true;
  }
  if (!any) out << " none";
  if (attempts > 0) {
    out << "; latency mean " << latency_sum_micros / static_cast<double>(attempts)
        << " us, p50 <= " << latency_quantile_upper_micros(0.5) << " us, p99 <= "
        << latency_quantile_upper_micros(0.99) << " us, max " << latency_max_micros << " us";
  }
  return out.str();
}

struct ModbusLink::Impl {
  modbus_t* ctx = nullptr;
  bool is_tcp = true;
  bool connected = false;
  bool ever_connected = false;
  bool needs_flush = false;  // a failed attempt may leave a late reply on the line
  ~Impl() {
    if (ctx) {
      if (connected) modbus_close(ctx);
      modbus_free(ctx);
    }
  }
};

namespace {

DeviceError invalid(std::string message) {
  DeviceError e;
  e.kind = ErrorKind::invalid_argument;
  e.message = std::move(message);
  return e;
}

void set_timeouts(modbus_t* ctx, std::chrono::milliseconds timeout) {
  const auto sec = static_cast<std::uint32_t>(timeout.count() / 1000);
  const auto usec = static_cast<std::uint32_t>((timeout.count() % 1000) * 1000);
  modbus_set_response_timeout(ctx, sec, usec);
  // Between bytes of one frame: a truncated reply fails after this, not after 500 ms (default).
  modbus_set_byte_timeout(ctx, sec, usec);
}

}  // namespace

ModbusLink::ModbusLink(std::unique_ptr<Impl> impl, std::string name, LinkOptions options)
    : impl_(std::move(impl)),
      name_(std::move(name)),
      options_(std::move(options)),
      log_(options_.log, options_.log_window) {}

ModbusLink::~ModbusLink() = default;

Result<std::shared_ptr<ModbusLink>> ModbusLink::tcp(const TcpEndpoint& endpoint,
                                                    LinkOptions options) {
  if (auto why = options.validate(); !why.empty()) return invalid("Modbus link options: " + why);
  if (endpoint.port <= 0 || endpoint.port > 65535) {
    return invalid("Modbus TCP port must be 1..65535, got " + std::to_string(endpoint.port));
  }
  const std::string port = std::to_string(endpoint.port);
  modbus_t* ctx = modbus_new_tcp_pi(endpoint.host.c_str(), port.c_str());
  if (!ctx) {
    return translate_modbus_error(errno, "Modbus TCP " + endpoint.host + ":" + port);
  }
  auto impl = std::make_unique<Impl>();
  impl->ctx = ctx;
  impl->is_tcp = true;
  set_timeouts(ctx, options.response_timeout);
  return std::shared_ptr<ModbusLink>(
      new ModbusLink(std::move(impl), "tcp " + endpoint.host + ":" + port, std::move(options)));
}

Result<std::shared_ptr<ModbusLink>> ModbusLink::rtu(const RtuEndpoint& endpoint,
                                                    LinkOptions options) {
  if (auto why = options.validate(); !why.empty()) return invalid("Modbus link options: " + why);
  if (endpoint.device.empty()) return invalid("Modbus RTU device path is empty");
  if (endpoint.parity != 'N' && endpoint.parity != 'E' && endpoint.parity != 'O') {
    return invalid("Modbus RTU parity must be N, E or O");
  }
  modbus_t* ctx = modbus_new_rtu(endpoint.device.c_str(), endpoint.baud, endpoint.parity,
                                 endpoint.data_bits, endpoint.stop_bits);
  if (!ctx) {
    return translate_modbus_error(errno, "Modbus RTU " + endpoint.device + " (baud " +
                                             std::to_string(endpoint.baud) + ")");
  }
  auto impl = std::make_unique<Impl>();
  impl->ctx = ctx;
  impl->is_tcp = false;
  set_timeouts(ctx, options.response_timeout);
  return std::shared_ptr<ModbusLink>(
      new ModbusLink(std::move(impl), "rtu " + endpoint.device, std::move(options)));
}

Status ModbusLink::connect_locked() {
  if (impl_->connected) {
    modbus_close(impl_->ctx);
    impl_->connected = false;
  }
  if (modbus_connect(impl_->ctx) == -1) {
    const int err = errno;
    return translate_modbus_error(err, name_ + ": connect");
  }
  impl_->connected = true;
  if (!impl_->is_tcp) modbus_flush(impl_->ctx);  // drop stale bytes left on the line
  return ok_status();
}

Status ModbusLink::connect() {
  std::lock_guard lock(mutex_);
  auto st = connect_locked();
  if (st) impl_->ever_connected = true;
  return st;
}

void ModbusLink::close() {
  std::lock_guard lock(mutex_);
  if (impl_->connected) modbus_close(impl_->ctx);
  impl_->connected = false;
}

bool ModbusLink::connected() const {
  std::lock_guard lock(mutex_);
  return impl_->connected;
}

LinkStats ModbusLink::stats() const {
  std::lock_guard lock(stats_mutex_);
  return stats_;
}

void ModbusLink::reset_stats() {
  std::lock_guard lock(stats_mutex_);
  stats_ = LinkStats{};
}

void ModbusLink::record_attempt(const ErrorKind* failed, double micros) {
  std::lock_guard lock(stats_mutex_);
  ++stats_.attempts;
  if (failed) ++stats_.errors[static_cast<std::size_t>(*failed)];
  std::size_t bucket = LinkStats::kBucketUpperMicros.size();
  for (std::size_t i = 0; i < LinkStats::kBucketUpperMicros.size(); ++i) {
    if (micros <= LinkStats::kBucketUpperMicros[i]) {
      bucket = i;
      break;
    }
  }
  ++stats_.latency[bucket];
  stats_.latency_sum_micros += micros;
  stats_.latency_max_micros = std::max(stats_.latency_max_micros, micros);
}

Status ModbusLink::transact(int unit, Op op, std::uint16_t address, std::uint16_t count,
                            std::uint16_t* read_into, const std::uint16_t* write_from) {
  const char* op_name = op == Op::read ? "read" : op == Op::write_one ? "write" : "write";
  const std::string what = name_ + " unit " + std::to_string(unit) + ": " + op_name + " " +
                           std::to_string(count) + " register(s) at " + std::to_string(address);
  const int max_unit = impl_->is_tcp ? 255 : 247;
  if (unit < 1 || unit > max_unit) {
    return invalid(what + ": unit id must be 1.." + std::to_string(max_unit));
  }
  if (count == 0 || count > (op == Op::read ? 125 : 123)) {
    return invalid(what + ": register count out of range for one Modbus frame");
  }
  {
    std::lock_guard lock(stats_mutex_);
    ++stats_.requests;
  }

  std::lock_guard lock(mutex_);
  int retries_left = options_.max_retries;
  int reconnects_left = options_.max_reconnects;
  auto backoff = std::chrono::duration<double, std::milli>(options_.backoff_initial);
  const auto backoff_max = std::chrono::duration<double, std::milli>(options_.backoff_max);
  bool reconnecting = false;
  auto wait_backoff = [&] {
    std::this_thread::sleep_for(backoff);
    backoff = std::min(backoff * options_.backoff_factor, backoff_max);
  };
  auto fail = [&](DeviceError e) -> Status {
    {
      std::lock_guard stats_lock(stats_mutex_);
      ++stats_.failures;
    }
    log_.log(LogLevel::error, name_ + "/fail/" + to_string(e.kind) + "/" + std::to_string(unit),
             e.describe());
    return e;
  };

  for (;;) {
    if (!impl_->connected) {
      auto st = connect_locked();
      if (!st) {
        DeviceError e = st.error();
        if (e.kind == ErrorKind::disconnected && reconnects_left-- > 0) {
          log_.log(LogLevel::warning, name_ + "/connect", e.describe() + "; trying again");
          wait_backoff();
          continue;
        }
        e.message = what + ": " + e.message;
        return fail(std::move(e));
      }
      if (impl_->ever_connected && reconnecting) {
        std::lock_guard stats_lock(stats_mutex_);
        ++stats_.reconnects;
        log_.log(LogLevel::info, name_ + "/reconnected", name_ + ": reconnected");
      }
      impl_->ever_connected = true;
      reconnecting = false;
    }

    if (impl_->needs_flush) {
      // A reply that arrives after its request gave up must not be taken for the next one's.
      modbus_flush(impl_->ctx);
      impl_->needs_flush = false;
    }
    modbus_set_slave(impl_->ctx, unit);
    const auto t0 = std::chrono::steady_clock::now();
    int rc = -1;
    switch (op) {
      case Op::read: rc = modbus_read_registers(impl_->ctx, address, count, read_into); break;
      case Op::write_one: rc = modbus_write_register(impl_->ctx, address, write_from[0]); break;
      case Op::write_many:
        rc = modbus_write_registers(impl_->ctx, address, count, write_from);
        break;
    }
    const int err = errno;  // read before anything else can change it
    const double micros =
        std::chrono::duration<double, std::micro>(std::chrono::steady_clock::now() - t0).count();

    const bool short_read = op == Op::read && rc != -1 && rc != count;
    if (rc != -1 && !short_read) {
      record_attempt(nullptr, micros);
      return ok_status();
    }
    DeviceError e = short_read ? DeviceError{ErrorKind::protocol, true, rc, "short reply",
                                             what + ": reply holds " + std::to_string(rc) +
                                                 " registers"}
                               : translate_modbus_error(err, what);
    record_attempt(&e.kind, micros);
    impl_->needs_flush = true;

    if (e.kind == ErrorKind::disconnected) {
      modbus_close(impl_->ctx);
      impl_->connected = false;
      if (reconnects_left-- > 0) {
        log_.log(LogLevel::warning, name_ + "/dropped", e.describe() + "; reconnecting");
        reconnecting = true;
        continue;
      }
      return fail(std::move(e));
    }
    const bool retry_kind = e.kind == ErrorKind::timeout || e.kind == ErrorKind::crc ||
                            (e.kind == ErrorKind::protocol && e.retryable);
    if (retry_kind && retries_left > 0) {
      const int attempt = options_.max_retries - retries_left + 1;
      --retries_left;
      {
        std::lock_guard stats_lock(stats_mutex_);
        ++stats_.retries;
      }
      log_.log(LogLevel::warning, name_ + "/retry/" + to_string(e.kind) + "/" + std::to_string(unit),
               e.describe() + "; retry " + std::to_string(attempt) + " of " +
                   std::to_string(options_.max_retries));
      wait_backoff();
      continue;
    }
    if (retry_kind) e.message += " (after " + std::to_string(options_.max_retries) + " retries)";
    return fail(std::move(e));
  }
}

Result<std::vector<std::uint16_t>> ModbusLink::read_registers(int unit, std::uint16_t address,
                                                              std::uint16_t count) {
  std::vector<std::uint16_t> out(count);
  auto st = transact(unit, Op::read, address, count, out.data(), nullptr);
  if (!st) return st.error();
  return out;
}

Status ModbusLink::write_register(int unit, std::uint16_t address, std::uint16_t value) {
  return transact(unit, Op::write_one, address, 1, nullptr, &value);
}

Status ModbusLink::write_registers(int unit, std::uint16_t address,
                                   std::span<const std::uint16_t> values) {
  if (values.size() > 123) {
    return invalid(name_ + ": write of " + std::to_string(values.size()) +
                   " registers exceeds one Modbus frame (123)");
  }
  return transact(unit, Op::write_many, address, static_cast<std::uint16_t>(values.size()),
                  nullptr, values.data());
}

}  // namespace gonio::drivers::modbus
