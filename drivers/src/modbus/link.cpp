#include <modbus.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/eventfd.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cmath>
#include <cstring>
#include <limits>
#include <sstream>
#include <thread>

#include "gonio/drivers/modbus_frame.hpp"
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

std::optional<std::string> LinkOptions::validate() const {
  if (response_timeout.count() <= 0) return "response_timeout must be positive";
  if (max_retries < 0 || max_retries > 20) return "max_retries must be 0..20";
  if (max_reconnects < 0 || max_reconnects > 20) return "max_reconnects must be 0..20";
  if (backoff_initial.count() < 0 || backoff_max < backoff_initial) {
    return "backoff_initial must be >= 0 and <= backoff_max";
  }
  if (!(backoff_factor >= 1.0)) return "backoff_factor must be >= 1";
  if (urgent_attempts < 1 || urgent_attempts > 5) {
    return "urgent_attempts must be 1..5 (an emergency stop's attempts, made back to back), got " +
           std::to_string(urgent_attempts);
  }
  if (urgent_response_timeout.count() <= 0 || urgent_response_timeout > response_timeout) {
    return "urgent_response_timeout must be 1 ms .. response_timeout, got " +
           std::to_string(urgent_response_timeout.count()) + " ms";
  }
  if (urgent_connect_timeout.count() <= 0 || urgent_connect_timeout > std::chrono::seconds(5)) {
    return "urgent_connect_timeout must be 1..5000 ms, got " +
           std::to_string(urgent_connect_timeout.count()) + " ms";
  }
  return std::nullopt;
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
      << failures << " failed, " << reconnects << " reconnects, " << urgent << " urgent, "
      << preempted << " pre-empted; errors:";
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


namespace {

using Clock = std::chrono::steady_clock;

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

template <class F>
struct ScopeExit {
  F f;
  ~ScopeExit() { f(); }
};
template <class F>
ScopeExit(F) -> ScopeExit<F>;

enum class Ready { fd, woken, timeout, failed };

// Waits until `fd` has `events`, or `wake_fd` (if >= 0) is readable, or the deadline passes. A
// ready `fd` wins over the wake: a reply that has begun is read first.
Ready wait_ready(int fd, short events, int wake_fd, Clock::time_point deadline) {
  for (;;) {
    pollfd fds[2] = {{fd, events, 0}, {wake_fd, POLLIN, 0}};
    const auto left = std::max(Clock::duration::zero(), deadline - Clock::now());
    const auto ns = std::chrono::duration_cast<std::chrono::nanoseconds>(left).count();
    const timespec ts{static_cast<time_t>(ns / 1000000000), static_cast<long>(ns % 1000000000)};
    const int rc = ::ppoll(fds, wake_fd >= 0 ? 2 : 1, &ts, nullptr);
    if (rc < 0) {
      if (errno == EINTR) continue;
      return Ready::failed;
    }
    if (rc == 0) return Ready::timeout;
    if (fds[0].revents != 0) return Ready::fd;
    return Ready::woken;
  }
}

// The whole frame, or -1 with errno. A frame is never left half sent on purpose: a TCP stream
// with half a frame in it is out of step, and the caller drops the connection.
int send_all(int fd, std::span<const std::uint8_t> frame, Clock::time_point deadline) {
  std::size_t sent = 0;
  while (sent < frame.size()) {
    const ssize_t n = ::send(fd, frame.data() + sent, frame.size() - sent, MSG_NOSIGNAL);
    if (n > 0) {
      sent += static_cast<std::size_t>(n);
      continue;
    }
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
      const Ready r = wait_ready(fd, POLLOUT, -1, deadline);
      if (r == Ready::fd) continue;
      if (r == Ready::timeout) errno = ETIMEDOUT;
      return -1;
    }
    if (n == 0) errno = EPIPE;
    return -1;
  }
  return static_cast<int>(sent);
}

}  // namespace

struct ModbusLink::Impl {
  struct Address {
    sockaddr_storage address{};
    socklen_t length = 0;
    int family = 0, socktype = 0, protocol = 0;
  };

  modbus_t* ctx = nullptr;
  bool is_tcp = true;
  std::string host, port;          // TCP: resolved at the first connect, then kept
  std::vector<Address> addresses;
  // RTU: one character's line time and the silent interval that ends a frame (3.5 characters,
  // 1.75 ms above 19200 baud: Modbus over serial line v1.02, 2.5.1.1), seconds.
  double char_seconds = 0.0, gap_seconds = 0.0;
  int wake_fd = -1;  // eventfd, readable while an urgent request is pending

  // The wire's state, guarded by wire_mutex_.
  bool connected = false;
  bool ever_connected = false;
  bool needs_flush = false;  // RTU: a late reply or the rest of a bad frame may be on the line
  std::uint16_t transaction = 0;
  std::vector<std::uint16_t> abandoned;  // TCP: ids given up on this connection (late replies)
  Clock::time_point quiet_at{};          // RTU: the line is silent from then on

  void remember(std::uint16_t id) {
    abandoned.push_back(id);
    if (abandoned.size() > 16) abandoned.erase(abandoned.begin());
  }
  void forget(std::uint16_t id) { std::erase(abandoned, id); }

  ~Impl() {
    if (ctx) {
      if (connected) modbus_close(ctx);
      modbus_free(ctx);
    }
    if (wake_fd >= 0) ::close(wake_fd);
  }
};

struct ModbusLink::Request {
  Request(const std::string& link, int unit, FunctionCode function, std::uint16_t address,
          std::uint16_t count) {
    frame.unit = unit;
    frame.function = function;
    frame.address = address;
    frame.count = count;
    what = link + " unit " + std::to_string(unit) + ": " +
           (function == FunctionCode::read_holding_registers ? "read " : "write ") +
           std::to_string(count) + " register(s) at " + std::to_string(address);
  }
  bool is_write() const { return frame.function != FunctionCode::read_holding_registers; }

  FrameRequest frame;
  std::uint16_t* read_into = nullptr;  // count registers
  bool urgent = false;
  std::string what;  // for messages
};

ModbusLink::ModbusLink(std::unique_ptr<Impl> impl, std::string name, LinkOptions options)
    : impl_(std::move(impl)),
      name_(std::move(name)),
      options_(std::move(options)),
      log_(options_.log, options_.log_window) {}

ModbusLink::~ModbusLink() = default;

namespace {

// The eventfd that wakes waits of normal requests when an urgent one comes; -1 with errno.
int make_wake_fd() { return ::eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK); }

}  // namespace

Result<std::shared_ptr<ModbusLink>> ModbusLink::tcp(const TcpEndpoint& endpoint,
                                                    LinkOptions options) {
  if (auto why = options.validate()) return invalid("Modbus link options: " + *why);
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
  impl->host = endpoint.host;
  impl->port = port;
  impl->wake_fd = make_wake_fd();
  if (impl->wake_fd < 0) {
    return translate_modbus_error(errno, "Modbus TCP " + endpoint.host + ":" + port + ": eventfd");
  }
  set_timeouts(ctx, options.response_timeout);
  return std::shared_ptr<ModbusLink>(
      new ModbusLink(std::move(impl), "tcp " + endpoint.host + ":" + port, std::move(options)));
}

Result<std::shared_ptr<ModbusLink>> ModbusLink::rtu(const RtuEndpoint& endpoint,
                                                    LinkOptions options) {
  if (auto why = options.validate()) return invalid("Modbus link options: " + *why);
  if (endpoint.device.empty()) return invalid("Modbus RTU device path is empty");
  if (endpoint.parity != 'N' && endpoint.parity != 'E' && endpoint.parity != 'O') {
    return invalid("Modbus RTU parity must be N, E or O");
  }
  if (endpoint.baud <= 0) {
    return invalid("Modbus RTU baud rate must be positive, got " + std::to_string(endpoint.baud));
  }
  if (endpoint.data_bits < 5 || endpoint.data_bits > 8) {
    return invalid("Modbus RTU data bits must be 5..8, got " + std::to_string(endpoint.data_bits));
  }
  if (endpoint.stop_bits != 1 && endpoint.stop_bits != 2) {
    return invalid("Modbus RTU stop bits must be 1 or 2, got " + std::to_string(endpoint.stop_bits));
  }
  if (options.rtu_frame_gap && (options.rtu_frame_gap->count() <= 0 || *options.rtu_frame_gap > std::chrono::seconds(1))) {
    return invalid("Modbus RTU frame gap must be 1 us .. 1 s, got " + std::to_string(options.rtu_frame_gap->count()) + " us");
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
  const int bits = 1 + endpoint.data_bits + (endpoint.parity == 'N' ? 0 : 1) + endpoint.stop_bits;
  impl->char_seconds = bits / static_cast<double>(endpoint.baud);
  impl->gap_seconds = options.rtu_frame_gap ? static_cast<double>(options.rtu_frame_gap->count()) * 1e-6
                     : endpoint.baud > 19200 ? 1.75e-3
                                             : 3.5 * impl->char_seconds;
  impl->wake_fd = make_wake_fd();
  if (impl->wake_fd < 0) {
    return translate_modbus_error(errno, "Modbus RTU " + endpoint.device + ": eventfd");
  }
  set_timeouts(ctx, options.response_timeout);
  return std::shared_ptr<ModbusLink>(
      new ModbusLink(std::move(impl), "rtu " + endpoint.device, std::move(options)));
}

void ModbusLink::drop_locked() {
  Impl& w = *impl_;
  if (w.connected) modbus_close(w.ctx);
  w.connected = false;
  w.needs_flush = false;
  w.abandoned.clear();
  connected_ = false;
}

Status ModbusLink::connect_locked(std::chrono::milliseconds timeout, bool abandonable,
                                  bool& preempted) {
  preempted = false;
  drop_locked();
  {
    std::lock_guard lock(stats_mutex_);
    ++stats_.connects;
  }
  if (impl_->is_tcp) return connect_tcp_locked(timeout, abandonable, preempted);
  // Opening a serial device does not block (libmodbus opens it with O_NDELAY).
  if (modbus_connect(impl_->ctx) == -1) {
    const int err = errno;
    return translate_modbus_error(err, name_ + ": connect");
  }
  impl_->connected = true;
  connected_ = true;
  modbus_flush(impl_->ctx);  // drop stale bytes left on the line
  impl_->quiet_at = Clock::now();
  return ok_status();
}

// libmodbus's own connect waits in select() for the whole timeout; this one also wakes for an
// urgent request, so a connect to a controller that does not answer never holds the wire for it.
Status ModbusLink::connect_tcp_locked(std::chrono::milliseconds timeout, bool abandonable,
                                      bool& preempted) {
  Impl& w = *impl_;
  if (w.addresses.empty()) {
    addrinfo hints{};
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_ADDRCONFIG;  // as libmodbus's modbus_new_tcp_pi connect does
    addrinfo* list = nullptr;
    const int rc = ::getaddrinfo(w.host.c_str(), w.port.c_str(), &hints, &list);
    if (rc != 0) {
      DeviceError e;
      e.kind = ErrorKind::disconnected;
      e.retryable = true;
      e.native_code = rc;
      e.native_text = ::gai_strerror(rc);
      e.message = name_ + ": connect: cannot resolve '" + w.host +
                  "'; check the rig file's endpoint and the name service";
      return e;
    }
    for (const addrinfo* a = list; a; a = a->ai_next) {
      Impl::Address address;
      std::memcpy(&address.address, a->ai_addr,
                  std::min<std::size_t>(a->ai_addrlen, sizeof address.address));
      address.length = a->ai_addrlen;
      address.family = a->ai_family;
      address.socktype = a->ai_socktype;
      address.protocol = a->ai_protocol;
      w.addresses.push_back(address);
    }
    ::freeaddrinfo(list);
  }
  const auto deadline = Clock::now() + timeout;
  int err = ECONNREFUSED;
  for (const Impl::Address& a : w.addresses) {
    const int s = ::socket(a.family, a.socktype | SOCK_NONBLOCK | SOCK_CLOEXEC, a.protocol);
    if (s < 0) {
      err = errno;
      continue;
    }
    const int one = 1;
    ::setsockopt(s, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);  // small frames: no Nagle delay
    int rc = ::connect(s, reinterpret_cast<const sockaddr*>(&a.address), a.length);
    if (rc == -1 && errno == EINPROGRESS) {
      const Ready r = wait_ready(s, POLLOUT, abandonable ? w.wake_fd : -1, deadline);
      if (r == Ready::woken) {
        ::close(s);
        preempted = true;
        return translate_modbus_error(ETIMEDOUT, name_ + ": connect given up for an urgent request");
      }
      if (r == Ready::fd) {
        int so_error = 0;
        socklen_t length = sizeof so_error;
        if (::getsockopt(s, SOL_SOCKET, SO_ERROR, &so_error, &length) == 0 && so_error == 0) {
          rc = 0;
        } else {
          err = so_error != 0 ? so_error : errno;
        }
      } else {
        err = r == Ready::timeout ? ETIMEDOUT : errno;
      }
    } else if (rc == -1) {
      err = errno;
    }
    if (rc == 0) {
      modbus_set_socket(w.ctx, s);
      w.connected = true;
      connected_ = true;
      return ok_status();
    }
    ::close(s);
    if (Clock::now() >= deadline) break;
  }
  return translate_modbus_error(err, name_ + ": connect");
}

std::unique_lock<std::mutex> ModbusLink::lock_wire() {
  std::unique_lock wire(wire_mutex_);
  while (!impl_->is_tcp) {
    const auto quiet = impl_->quiet_at;
    if (Clock::now() >= quiet) break;
    // A frame went out less than its line time and the 3.5-character silence ago (an attempt
    // abandoned for an urgent request): the next frame waits for that silence, off the wire.
    wire.unlock();
    std::this_thread::sleep_until(quiet);
    wire.lock();
  }
  return wire;
}

void ModbusLink::wait_for_no_urgent() {
  if (!urgent_pending()) return;
  std::unique_lock gate(gate_mutex_);
  gate_cv_.wait(gate, [&] { return urgent_pending_.load() == 0; });
}

Status ModbusLink::connect() {
  for (;;) {
    wait_for_no_urgent();
    auto wire = lock_wire();
    if (urgent_pending()) continue;
    bool preempted = false;
    auto st = connect_locked(options_.response_timeout, true, preempted);
    if (preempted) continue;
    if (st) impl_->ever_connected = true;
    return st;
  }
}

void ModbusLink::close() {
  std::lock_guard wire(wire_mutex_);
  drop_locked();
}

bool ModbusLink::connected() const { return connected_.load(); }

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

void ModbusLink::hold_writes(int unit) {
  if (unit < 0 || unit > 255) return;
  held_[static_cast<std::size_t>(unit)].store(true);
  { std::lock_guard gate(gate_mutex_); }  // a backoff of a write to this unit re-checks now
  gate_cv_.notify_all();
}

void ModbusLink::release_writes(int unit) {
  if (unit < 0 || unit > 255) return;
  held_[static_cast<std::size_t>(unit)].store(false);
}

bool ModbusLink::writes_held(int unit) const {
  return unit >= 0 && unit <= 255 && held_[static_cast<std::size_t>(unit)].load();
}

DeviceError ModbusLink::held_refusal(const Request& request) const {
  DeviceError e;
  e.kind = ErrorKind::device_fault;
  e.message = request.what + " refused: an emergency stop holds unit " +
              std::to_string(request.frame.unit) + " (nothing was sent); release the stop first";
  return e;
}

void ModbusLink::note_preempted(const Request& request) {
  {
    std::lock_guard lock(stats_mutex_);
    ++stats_.preempted;
  }
  log_.log(LogLevel::warning, name_ + "/preempted",
           request.what +
               ": gave way to an urgent request (emergency stop); it goes out again after it");
}

Status ModbusLink::fail(const Request& request, DeviceError e) {
  {
    std::lock_guard lock(stats_mutex_);
    ++stats_.failures;
  }
  log_.log(LogLevel::error,
           name_ + "/fail/" + to_string(e.kind) + "/" + std::to_string(request.frame.unit),
           e.describe());
  return e;
}

Status ModbusLink::check_request(const Request& r) const {
  const int max_unit = impl_->is_tcp ? 255 : 247;
  if (r.frame.unit < 1 || r.frame.unit > max_unit) {
    return invalid(r.what + ": unit id must be 1.." + std::to_string(max_unit));
  }
  const std::uint16_t max_count = r.is_write() ? 123 : 125;
  if (r.frame.count == 0 || r.frame.count > max_count) {
    return invalid(r.what + ": register count out of range for one Modbus frame");
  }
  return ok_status();
}

Status ModbusLink::attempt_locked(Request& rq, AttemptEnd& end) {
  Impl& w = *impl_;
  end = AttemptEnd::done;
  // Checked here, under the wire lock, right before the frame would go out: a write to a held
  // unit either went out before the emergency stop's write (which stops what it started) or is
  // refused.
  if (!rq.urgent && rq.is_write() && writes_held(rq.frame.unit)) {
    end = AttemptEnd::held;
    return held_refusal(rq);
  }
  if (w.needs_flush) {
    // Input only: the last frame sent is still leaving the line (lock_wire waited for it).
    if (w.is_tcp) modbus_flush(w.ctx);
    else ::tcflush(modbus_get_socket(w.ctx), TCIFLUSH);
    w.needs_flush = false;
  }
  modbus_set_slave(w.ctx, rq.frame.unit);  // RTU: libmodbus skips other units' frames as it reads
  const int fd = modbus_get_socket(w.ctx);
  const std::vector<std::uint8_t> request = encode_request(rq.frame);
  std::uint16_t transaction = 0;
  const auto t0 = Clock::now();
  auto micros = [&] {
    return std::chrono::duration<double, std::micro>(Clock::now() - t0).count();
  };
  // A failed attempt may leave its reply to come late: TCP remembers its transaction id, RTU
  // flushes the line before the next frame.
  auto failed = [&](DeviceError e) -> Status {
    record_attempt(&e.kind, micros());
    if (e.kind == ErrorKind::disconnected) {
      drop_locked();
    } else if (w.is_tcp) {
      w.remember(transaction);
      if (e.kind == ErrorKind::protocol) w.needs_flush = true;  // the stream may be out of step
    } else {
      w.needs_flush = true;
    }
    return e;
  };

  int sent = -1;
  Clock::time_point frame_over{};  // RTU: the frame has left the line and its silence has passed
  const auto timeout = rq.urgent ? urgent_timeout(request.size()) : options_.response_timeout;
  if (w.is_tcp) {
    transaction = ++w.transaction;
    const std::vector<std::uint8_t> adu = encode_tcp_adu(transaction, request);
    sent = send_all(fd, adu, t0 + timeout);
  } else {
    sent = modbus_send_raw_request(w.ctx, request.data(), static_cast<int>(request.size()));
    const double line = static_cast<double>(request.size() + 2) * w.char_seconds + w.gap_seconds;
    frame_over = Clock::now() +
                 std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(line));
  }
  if (sent == -1) {
    const int err = errno;
    DeviceError e = translate_modbus_error(err, rq.what);
    Status st = failed(e);
    if (w.is_tcp && w.connected) drop_locked();  // a frame may be half sent: the stream is lost
    return st;
  }

  const auto deadline = t0 + timeout;
  int discarded = 0;
  std::uint8_t reply[MODBUS_MAX_ADU_LENGTH];
  for (;;) {
    const Ready ready = wait_ready(fd, POLLIN, rq.urgent ? -1 : w.wake_fd, deadline);
    if (ready == Ready::woken) {
      // No byte of the reply yet: the wire goes to the urgent request. Its reply, if it comes,
      // is discarded (TCP: by transaction id; RTU: flushed or told apart by what it says).
      record_attempt(nullptr, micros());
      if (w.is_tcp) {
        w.remember(transaction);
      } else {
        w.needs_flush = true;
        // Only here can the next frame follow this one too closely: a reply or a timeout means
        // the line has been silent since.
        w.quiet_at = frame_over;
      }
      end = AttemptEnd::preempted;
      return ok_status();
    }
    if (ready == Ready::timeout) {
      DeviceError e = translate_modbus_error(ETIMEDOUT, rq.what);
      if (discarded > 0) {
        e.message += " (" + std::to_string(discarded) +
                     " frame(s) answering other requests discarded)";
      }
      return failed(std::move(e));
    }
    if (ready == Ready::failed) {
      const int err = errno;
      return failed(translate_modbus_error(err, rq.what));
    }
    const int rc = modbus_receive_confirmation(w.ctx, reply);
    if (rc == -1) {
      const int err = errno;
      return failed(translate_modbus_error(err, rq.what));
    }
    if (rc == 0) {  // RTU: another unit's frame, skipped by libmodbus
      ++discarded;
      continue;
    }
    const std::span<const std::uint8_t> frame(reply, static_cast<std::size_t>(rc));
    const ReplyCheck check =
        w.is_tcp ? check_tcp_reply(rq.frame, transaction, w.abandoned, frame)
                 : check_rtu_reply(rq.frame, frame.first(frame.size() >= 2 ? frame.size() - 2 : 0));
    switch (check.verdict) {
      case ReplyVerdict::ok:
        if (rq.read_into) std::copy(check.registers.begin(), check.registers.end(), rq.read_into);
        record_attempt(nullptr, micros());
        return ok_status();
      case ReplyVerdict::exception: {
        const int code = check.exception_code;
        DeviceError e;
        if (code >= 1 && code < MODBUS_EXCEPTION_MAX) {
          e = translate_modbus_error(MODBUS_ENOBASE + code, rq.what);
        } else {
          // A device-specific code libmodbus has no name for (Applied Motion's 11h not readable,
          // 12h not writable, 13h out of range): a refusal all the same, not a garbled frame.
          e.kind = ErrorKind::exception;
          e.native_code = code;
          e.native_text = "device-specific Modbus exception";
          e.message = rq.what + ": the device refused the request with Modbus exception " + std::to_string(code);
        }
        record_attempt(&e.kind, micros());
        return e;
      }
      case ReplyVerdict::stale:
        if (w.is_tcp) w.forget(static_cast<std::uint16_t>((frame[0] << 8) | frame[1]));
        ++discarded;
        continue;
      case ReplyVerdict::unexpected: {
        DeviceError e = translate_modbus_error(EMBBADDATA, rq.what);
        e.message += ": " + check.why;
        return failed(std::move(e));
      }
    }
  }
}

Status ModbusLink::transact(Request& rq) {
  if (auto st = check_request(rq); !st) return st;
  {
    std::lock_guard lock(stats_mutex_);
    ++stats_.requests;
  }
  int retries_left = options_.max_retries;
  int reconnects_left = options_.max_reconnects;
  auto backoff = std::chrono::duration<double, std::milli>(options_.backoff_initial);
  const auto backoff_max = std::chrono::duration<double, std::milli>(options_.backoff_max);
  bool reconnecting = false, reconnected = false;
  // Off the wire. Ends early when an urgent request comes or has come since this attempt began
  // (this one yields to it and goes again right after: the link has just been used), or when
  // this write's unit is held (it is refused).
  std::uint64_t done_before_attempt = 0;
  auto wait_backoff = [&] {
    const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(backoff);
    std::unique_lock gate(gate_mutex_);
    const std::uint64_t done = done_before_attempt;
    gate_cv_.wait_until(gate, deadline, [&] {
      return urgent_pending_.load() > 0 || urgent_done_ != done ||
             (rq.is_write() && writes_held(rq.frame.unit));
    });
    backoff = std::min(backoff * options_.backoff_factor, backoff_max);
  };

  for (;;) {
    wait_for_no_urgent();  // their retries, backoffs and reconnects wait for urgent requests
    {
      std::lock_guard gate(gate_mutex_);
      done_before_attempt = urgent_done_;
    }
    auto wire = lock_wire();
    if (urgent_pending()) continue;  // one came meanwhile: it takes the wire first
    // A held write is refused before it reconnects; attempt_locked checks again before it sends.
    if (rq.is_write() && writes_held(rq.frame.unit)) return held_refusal(rq);

    if (!impl_->connected) {
      bool preempted = false;
      auto st = connect_locked(options_.response_timeout, true, preempted);
      if (preempted) {
        wire.unlock();
        note_preempted(rq);
        continue;
      }
      if (!st) {
        wire.unlock();
        DeviceError e = st.error();
        const bool again = e.kind == ErrorKind::disconnected || e.kind == ErrorKind::timeout;
        if (again && reconnects_left-- > 0) {
          log_.log(LogLevel::warning, name_ + "/connect", e.describe() + "; trying again");
          wait_backoff();
          continue;
        }
        e.message = rq.what + ": " + e.message;
        return fail(rq, std::move(e));
      }
      reconnected = impl_->ever_connected && reconnecting;
      impl_->ever_connected = true;
      reconnecting = false;
    }

    AttemptEnd end = AttemptEnd::done;
    auto st = attempt_locked(rq, end);
    wire.unlock();
    if (reconnected) {  // logged off the wire: a slow sink never delays the next request
      reconnected = false;
      {
        std::lock_guard stats_lock(stats_mutex_);
        ++stats_.reconnects;
      }
      log_.log(LogLevel::info, name_ + "/reconnected", name_ + ": reconnected");
    }
    if (end == AttemptEnd::preempted) {
      note_preempted(rq);  // not a retry: the device did nothing wrong
      continue;
    }
    if (end == AttemptEnd::held || st) return st;

    DeviceError e = st.error();
    if (e.kind == ErrorKind::disconnected) {
      if (reconnects_left-- > 0) {
        log_.log(LogLevel::warning, name_ + "/dropped", e.describe() + "; reconnecting");
        reconnecting = true;
        continue;
      }
      return fail(rq, std::move(e));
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
      log_.log(LogLevel::warning,
               name_ + "/retry/" + to_string(e.kind) + "/" + std::to_string(rq.frame.unit),
               e.describe() + "; retry " + std::to_string(attempt) + " of " +
                   std::to_string(options_.max_retries));
      wait_backoff();
      continue;
    }
    if (retry_kind) e.message += " (after " + std::to_string(options_.max_retries) + " retries)";
    return fail(rq, std::move(e));
  }
}

std::chrono::milliseconds ModbusLink::urgent_timeout(std::size_t request_bytes) const {
  // RTU: the request and its reply (a write's echo is as long as the request) on the line at its
  // baud, each with its CRC and silent gap, twice over, plus 5 ms for the controller.
  const double line = 2.0 * (2.0 * static_cast<double>(request_bytes + 2) * impl_->char_seconds + 2.0 * impl_->gap_seconds);
  const auto rtu = std::chrono::milliseconds(static_cast<long>(std::ceil(line * 1e3)) + 5);
  return std::min(options_.response_timeout, std::max(options_.urgent_response_timeout, rtu));
}

Status ModbusLink::transact_urgent(Request& rq) {
  if (auto st = check_request(rq); !st) return st;
  {
    std::lock_guard lock(stats_mutex_);
    ++stats_.requests;
    ++stats_.urgent;
  }
  {
    std::lock_guard gate(gate_mutex_);
    if (urgent_pending_.fetch_add(1) == 0) {
      const std::uint64_t one = 1;
      [[maybe_unused]] const ssize_t n = ::write(impl_->wake_fd, &one, sizeof one);
    }
  }
  gate_cv_.notify_all();  // a backoff under way ends: its request waits for this one
  ScopeExit finished{[this] {
    {
      std::lock_guard gate(gate_mutex_);
      if (urgent_pending_.fetch_sub(1) == 1) {
        std::uint64_t value = 0;
        [[maybe_unused]] const ssize_t n = ::read(impl_->wake_fd, &value, sizeof value);
      }
      ++urgent_done_;
    }
    gate_cv_.notify_all();
  }};

  DeviceError last;
  bool again = false;
  const int attempts = options_.urgent_attempts;
  for (int k = 1;; ++k) {
    Status st = ok_status();
    bool connect_failed = false;
    {
      // Normal requests yield now: this waits at most for a frame already on the wire.
      auto wire = lock_wire();
      if (!impl_->connected) {
        bool preempted = false;
        st = connect_locked(options_.urgent_connect_timeout, false, preempted);
        connect_failed = !st;
        if (st) impl_->ever_connected = true;
      }
      AttemptEnd end = AttemptEnd::done;
      if (!connect_failed) st = attempt_locked(rq, end);
    }
    if (st) return st;
    last = st.error();
    if (connect_failed) {
      last.message = rq.what + ": " + last.message +
                     " (one immediate connect tried, nothing was sent: the write is not confirmed)";
      return fail(rq, std::move(last));
    }
    again = last.kind == ErrorKind::timeout || last.kind == ErrorKind::crc ||
            last.kind == ErrorKind::disconnected ||
            (last.kind == ErrorKind::protocol && last.retryable);
    if (!again || k >= attempts) break;
    {
      std::lock_guard stats_lock(stats_mutex_);
      ++stats_.retries;
    }
    log_.log(LogLevel::warning, name_ + "/urgent-retry/" + std::to_string(rq.frame.unit),
             last.describe() + "; urgent attempt " + std::to_string(k) + " of " +
                 std::to_string(attempts) + " failed, trying again at once");
  }
  if (again) {
    last.message += " (" + std::to_string(attempts) + " urgent attempt(s), none confirmed)";
  }
  return fail(rq, std::move(last));
}

Result<std::vector<std::uint16_t>> ModbusLink::read_registers(int unit, std::uint16_t address,
                                                              std::uint16_t count) {
  std::vector<std::uint16_t> out(count);
  Request rq(name_, unit, FunctionCode::read_holding_registers, address, count);
  rq.read_into = out.data();
  auto st = transact(rq);
  if (!st) return st.error();
  return out;
}

Status ModbusLink::write_register(int unit, std::uint16_t address, std::uint16_t value) {
  Request rq(name_, unit, FunctionCode::write_single_register, address, 1);
  rq.frame.values = {value};
  return transact(rq);
}

Status ModbusLink::write_register_urgent(int unit, std::uint16_t address, std::uint16_t value) {
  Request rq(name_, unit, FunctionCode::write_single_register, address, 1);
  rq.frame.values = {value};
  rq.urgent = true;
  rq.what += " (urgent)";
  return transact_urgent(rq);
}

Status ModbusLink::write_registers(int unit, std::uint16_t address,
                                   std::span<const std::uint16_t> values) {
  if (values.size() > 123) {
    return invalid(name_ + ": write of " + std::to_string(values.size()) +
                   " registers exceeds one Modbus frame (123)");
  }
  Request rq(name_, unit, FunctionCode::write_multiple_registers, address,
             static_cast<std::uint16_t>(values.size()));
  rq.frame.values.assign(values.begin(), values.end());
  return transact(rq);
}

}  // namespace gonio::drivers::modbus
