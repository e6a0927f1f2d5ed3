#include "gonio/sim/modbus_server.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <modbus/modbus.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <algorithm>
#include <cerrno>
#include <cstring>
#include <stdexcept>

namespace gonio::sim {
namespace {

constexpr int gateway_target_failed = 0x0B;  // Modbus exception: no device behind this unit id
constexpr int poll_interval_us = 50000;      // how long a listener waits before checking stop

std::string errno_text(const std::string& what) {
  return what + ": " + std::strerror(errno);
}

// CRC-16/MODBUS (polynomial 0xA001 reflected, initial 0xFFFF), sent low byte first.
std::uint16_t crc16(const std::uint8_t* data, std::size_t length) {
  std::uint16_t crc = 0xFFFF;
  for (std::size_t i = 0; i < length; ++i) {
    crc = static_cast<std::uint16_t>(crc ^ data[i]);
    for (int bit = 0; bit < 8; ++bit)
      crc = (crc & 1u) ? static_cast<std::uint16_t>((crc >> 1) ^ 0xA001u)
                       : static_cast<std::uint16_t>(crc >> 1);
  }
  return crc;
}

int word_at(const std::uint8_t* p) { return (p[0] << 8) | p[1]; }

void put_word(std::vector<std::uint8_t>& out, int value) {
  out.push_back(static_cast<std::uint8_t>((value >> 8) & 0xff));
  out.push_back(static_cast<std::uint8_t>(value & 0xff));
}

bool write_all(int fd, const std::uint8_t* data, std::size_t length, bool socket) {
  while (length > 0) {
    const ssize_t n = socket ? ::send(fd, data, length, MSG_NOSIGNAL) : ::write(fd, data, length);
    if (n < 0) {
      if (errno == EINTR) continue;
      return false;
    }
    data += n;
    length -= static_cast<std::size_t>(n);
  }
  return true;
}

}  // namespace

struct ModbusServer::Listener {
  bool tcp = true;
  modbus_t* ctx = nullptr;
  int listen_fd = -1;
  std::vector<int> clients;
  int master_fd = -1, slave_fd = -1;  // rtu: the server end and a held-open client end
  int baud = 0;
  RtuLineSettings line;
  std::vector<SimAxis*> axes;
  ModbusEndpoint endpoint;
  std::thread thread;
  std::atomic<std::uint64_t> requests{0}, replies{0}, exceptions{0}, faults{0}, connections{0}, bad_frames{0},
      unheard{0};

  // Bits of one character on the line: start, data, parity, stop.
  int bits_per_character() const { return 1 + line.data_bits + (line.parity == 'N' ? 0 : 1) + line.stop_bits; }

  ~Listener() {
    for (int fd : clients) ::close(fd);
    if (listen_fd >= 0) ::close(listen_fd);
    if (master_fd >= 0) ::close(master_fd);
    if (slave_fd >= 0) ::close(slave_fd);
    if (ctx) modbus_free(ctx);  // the fds were closed above; libmodbus does not own them
  }

  SimAxis* axis_for(int unit) const {
    for (SimAxis* axis : axes)
      if (axis->unit() == unit) return axis;
    return nullptr;
  }
};

namespace {

enum class Outcome { keep, close };

// One request's PDU on one axis (not broadcast, no fault): the reply PDU.
std::vector<std::uint8_t> execute(SimAxis& axis, int function, const std::uint8_t* pdu, int pdu_length) {
  std::vector<std::uint8_t> reply;
  auto exception = [&](int code) {
    reply = {static_cast<std::uint8_t>(function | 0x80), static_cast<std::uint8_t>(code)};
  };
  const int max = axis.max_registers();
  if (!axis.accepts_function(function)) {
    exception(modbus_exception::illegal_function);
  } else if (function == 0x03 && pdu_length == 5) {
    const int address = word_at(pdu + 1), count = word_at(pdu + 3);
    std::uint16_t values[125];
    if (count < 1 || count > 125) {
      exception(count > max ? axis.too_many_registers_exception() : modbus_exception::illegal_value);
    } else if (count > max) {
      exception(axis.too_many_registers_exception());
    } else if (const int code = axis.read_registers(address, count, values); code != 0) {
      exception(code);
    } else {
      reply = {0x03, static_cast<std::uint8_t>(2 * count)};
      for (int i = 0; i < count; ++i) put_word(reply, values[i]);
    }
  } else if (function == 0x06 && pdu_length == 5) {
    const int address = word_at(pdu + 1);
    const auto value = static_cast<std::uint16_t>(word_at(pdu + 3));
    if (const int code = axis.write_registers(address, 1, &value); code != 0) {
      exception(code);
    } else {
      reply.assign(pdu, pdu + 5);  // echo of address and value
    }
  } else if (function == 0x10 && pdu_length >= 6) {
    const int address = word_at(pdu + 1), count = word_at(pdu + 3), bytes = pdu[5];
    std::uint16_t values[123];
    if (count < 1 || count > 123 || bytes != 2 * count || pdu_length != 6 + bytes) {
      exception(count > max ? axis.too_many_registers_exception() : modbus_exception::illegal_value);
    } else if (count > max) {
      exception(axis.too_many_registers_exception());
    } else {
      for (int i = 0; i < count; ++i) values[i] = static_cast<std::uint16_t>(word_at(pdu + 6 + 2 * i));
      if (const int code = axis.write_registers(address, count, values); code != 0) {
        exception(code);
      } else {
        reply.assign(pdu, pdu + 5);  // function, address, count
      }
    }
  } else {
    exception(modbus_exception::illegal_function);
  }
  return reply;
}

// Decodes one request (framing and CRC checked), runs it on the axis of its unit and sends the
// reply, applying any scripted fault.
Outcome handle_request(ModbusServer::Listener& l, const VirtualClock& clock, FaultScript* faults,
                       const ModbusServerOptions& options, int fd, const std::uint8_t* req,
                       int length) {
  const int header = l.tcp ? 7 : 1;  // MBAP header / slave address
  const int checksum = l.tcp ? 0 : 2;
  if (length < header + 1 + checksum) return Outcome::keep;
  const int unit = req[header - 1];
  const int function = req[header];
  const std::uint8_t* pdu = req + header;
  const int pdu_length = length - header - checksum;

  SimAxis* axis = l.axis_for(unit);
  const bool broadcast = !l.tcp && unit == 0;  // RTU broadcast: every slave acts, none replies
  if (broadcast) {
    ++l.requests;
    for (SimAxis* each : l.axes) (void)execute(*each, function, pdu, pdu_length);
    return Outcome::keep;
  }
  // RTU: a frame for a unit this line does not have is another slave's: silence.
  if (!l.tcp && !axis) return Outcome::keep;
  ++l.requests;

  std::vector<std::uint8_t> reply;  // the PDU: function code and data
  bool corrupt = false, lost_reply = false;
  if (!axis) {
    reply = {static_cast<std::uint8_t>(function | 0x80), static_cast<std::uint8_t>(gateway_target_failed)};
  } else {
    std::optional<Fault> fault;
    if (faults) fault = faults->on_event(FaultSite::modbus, unit);
    if (fault) ++l.faults;
    if (fault && fault->kind == FaultKind::modbus_timeout) return Outcome::keep;
    if (fault && fault->kind == FaultKind::modbus_drop) return l.tcp ? Outcome::close : Outcome::keep;
    if (fault && fault->kind == FaultKind::modbus_exception) {
      reply = {static_cast<std::uint8_t>(function | 0x80), static_cast<std::uint8_t>(fault->code)};
    } else {
      corrupt = fault && fault->kind == FaultKind::modbus_crc;
      lost_reply = fault && fault->kind == FaultKind::modbus_lost_reply;
      reply = execute(*axis, function, pdu, pdu_length);
    }
  }
  if (lost_reply) return Outcome::keep;  // done, but the reply never reaches the master
  if (reply[0] & 0x80) ++l.exceptions; else ++l.replies;

  std::vector<std::uint8_t> frame;
  if (l.tcp) {
    // MBAP: transaction id echoed (garbled on a crc fault), protocol 0, length, unit.
    const int transaction = word_at(req) ^ (corrupt ? 0x5a5a : 0);
    put_word(frame, transaction);
    put_word(frame, 0);
    put_word(frame, static_cast<int>(reply.size()) + 1);
    frame.push_back(static_cast<std::uint8_t>(unit));
    frame.insert(frame.end(), reply.begin(), reply.end());
    clock.sleep_for(options.tcp_latency);
  } else {
    frame.push_back(static_cast<std::uint8_t>(unit));
    frame.insert(frame.end(), reply.begin(), reply.end());
    std::uint16_t crc = crc16(frame.data(), frame.size());
    if (corrupt) crc = static_cast<std::uint16_t>(crc ^ 0xFFFF);
    frame.push_back(static_cast<std::uint8_t>(crc & 0xff));
    frame.push_back(static_cast<std::uint8_t>(crc >> 8));
    // The line time of request and reply at the line's baud, plus a 3.5-character gap each.
    const double characters = static_cast<double>(length) + static_cast<double>(frame.size()) + 7.0;
    clock.sleep_for(characters * l.bits_per_character() / l.baud);
  }
  if (!write_all(fd, frame.data(), frame.size(), l.tcp)) return Outcome::close;
  return Outcome::keep;
}

void serve_tcp(ModbusServer::Listener& l, const VirtualClock& clock, FaultScript* faults,
               const ModbusServerOptions& options, const std::atomic<bool>& stopping) {
  std::uint8_t request[MODBUS_TCP_MAX_ADU_LENGTH];
  while (!stopping.load()) {
    std::vector<pollfd> fds;
    fds.push_back({l.listen_fd, POLLIN, 0});
    for (int fd : l.clients) fds.push_back({fd, POLLIN, 0});
    const int ready = ::poll(fds.data(), fds.size(), poll_interval_us / 1000);
    if (ready <= 0) continue;  // timeout (check stop) or EINTR
    if (fds[0].revents & POLLIN) {
      const int fd = ::accept4(l.listen_fd, nullptr, nullptr, SOCK_CLOEXEC);
      if (fd >= 0) {
        const int one = 1;
        ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
        l.clients.push_back(fd);
        ++l.connections;
      }
    }
    std::vector<int> closed;
    for (std::size_t i = 1; i < fds.size(); ++i) {
      if (!(fds[i].revents & (POLLIN | POLLHUP | POLLERR))) continue;
      const int fd = fds[i].fd;
      modbus_set_socket(l.ctx, fd);
      const int length = modbus_receive(l.ctx, request);
      // -1: the peer closed, a broken frame or a stalled partial frame: the connection is done.
      if (length < 0 ||
          handle_request(l, clock, faults, options, fd, request, length) == Outcome::close)
        closed.push_back(fd);
    }
    for (int fd : closed) {
      ::close(fd);
      l.clients.erase(std::find(l.clients.begin(), l.clients.end(), fd));
    }
  }
}

// The length of an RTU request frame from its first bytes (unit, function, ...), CRC included;
// 0 while more bytes are needed to tell, -1 for a function whose requests have no known length.
int rtu_request_length(const std::vector<std::uint8_t>& frame) {
  if (frame.size() < 2) return 0;
  switch (frame[1]) {
    case 0x01: case 0x02: case 0x03: case 0x04: case 0x05: case 0x06: case 0x08:
      return 8;
    case 0x07: case 0x0B: case 0x0C: case 0x11:
      return 4;
    case 0x0F: case 0x10:
      return frame.size() < 7 ? 0 : 9 + frame[6];
    case 0x16:
      return 10;
    case 0x17:
      return frame.size() < 11 ? 0 : 13 + frame[10];
    default:
      return -1;
  }
}

// Whether the master's port (the pty's settings, which the master side reads back) has the
// line's baud and stop bits.
bool master_matches(const ModbusServer::Listener& l) {
  termios tio{};
  if (::tcgetattr(l.master_fd, &tio) != 0) return true;  // cannot tell: assume it does
  const speed_t speed = ::cfgetospeed(&tio);
  const bool two_stop = (tio.c_cflag & CSTOPB) != 0;
  static const std::pair<int, speed_t> speeds[] = {
      {1200, B1200},     {2400, B2400},     {4800, B4800},     {9600, B9600},     {19200, B19200},
      {38400, B38400},   {57600, B57600},   {115200, B115200}, {230400, B230400}, {460800, B460800},
      {500000, B500000}, {921600, B921600}, {1000000, B1000000}};
  for (const auto& [baud, code] : speeds)
    if (baud == l.line.baud) return speed == code && two_stop == (l.line.stop_bits == 2);
  return two_stop == (l.line.stop_bits == 2);  // a baud termios has no code for: not checked
}

void serve_rtu(ModbusServer::Listener& l, const VirtualClock& clock, FaultScript* faults,
               const ModbusServerOptions& options, const std::atomic<bool>& stopping) {
  std::vector<std::uint8_t> frame;
  // A frame stops growing for this long (wall time, far above a pty's delivery of one write):
  // whatever came is all there is of it.
  constexpr int kIdleMs = 20;
  while (!stopping.load()) {
    pollfd fd{l.master_fd, POLLIN, 0};
    const int ready = ::poll(&fd, 1, frame.empty() ? poll_interval_us / 1000 : kIdleMs);
    if (ready < 0) continue;  // EINTR
    if (ready == 0) {
      if (!frame.empty()) {  // cut short, or a function of no known length: dropped
        ++l.bad_frames;
        frame.clear();
      }
      continue;
    }
    std::uint8_t buffer[512];
    const ssize_t n = ::read(l.master_fd, buffer, sizeof buffer);
    if (n <= 0) continue;
    frame.insert(frame.end(), buffer, buffer + n);
    for (;;) {
      const int expected = rtu_request_length(frame);
      if (expected == 0 || (expected > 0 && static_cast<int>(frame.size()) < expected)) break;
      const std::size_t length = expected > 0 ? static_cast<std::size_t>(expected) : frame.size();
      if (expected < 0) break;  // the idle timeout ends it
      const std::uint16_t crc = crc16(frame.data(), length - 2);
      const bool crc_ok = frame[length - 2] == (crc & 0xff) && frame[length - 1] == (crc >> 8);
      if (!crc_ok) {  // out of step or corrupt: drop what came, as a slave resyncs on silence
        ++l.bad_frames;
        frame.clear();
        break;
      }
      if (!master_matches(l)) {
        ++l.unheard;  // at another baud the bytes would have been garbage
      } else {
        handle_request(l, clock, faults, options, l.master_fd, frame.data(), static_cast<int>(length));
      }
      frame.erase(frame.begin(), frame.begin() + static_cast<std::ptrdiff_t>(length));
    }
  }
}

}  // namespace

ModbusServer::ModbusServer(const VirtualClock& clock, FaultScript* faults,
                           ModbusServerOptions options)
    : clock_(clock), faults_(faults), options_(options) {}

ModbusServer::~ModbusServer() { stop(); }

int ModbusServer::add_tcp(const std::vector<SimAxis*>& axes, const std::string& host, int port) {
  if (stopping_.load()) throw std::runtime_error("Modbus server is stopped");
  if (axes.empty()) throw std::runtime_error("Modbus TCP listener needs at least one axis");
  for (std::size_t i = 0; i < axes.size(); ++i)
    for (std::size_t j = i + 1; j < axes.size(); ++j)
      if (axes[i]->unit() == axes[j]->unit())
        throw std::runtime_error("axes " + axes[i]->name() + " and " + axes[j]->name() +
                                 " share unit id " + std::to_string(axes[i]->unit()) +
                                 " on one Modbus TCP listener: give each axis its own unit");
  auto listener = std::make_unique<Listener>();
  listener->tcp = true;
  listener->axes = axes;
  listener->ctx = modbus_new_tcp(host.c_str(), port);
  if (!listener->ctx) throw std::runtime_error(errno_text("modbus_new_tcp " + host));
  listener->listen_fd = modbus_tcp_listen(listener->ctx, 16);
  if (listener->listen_fd < 0)
    throw std::runtime_error("cannot listen for Modbus TCP on " + host + ":" +
                             std::to_string(port) + ": " + modbus_strerror(errno) +
                             " (is the port in use? port 0 picks a free one)");
  ::fcntl(listener->listen_fd, F_SETFD, FD_CLOEXEC);
  sockaddr_in bound{};
  socklen_t size = sizeof bound;
  if (::getsockname(listener->listen_fd, reinterpret_cast<sockaddr*>(&bound), &size) != 0)
    throw std::runtime_error(errno_text("getsockname"));
  const int bound_port = ntohs(bound.sin_port);
  // A client that sends half a frame must not hold the listener: give up on it after 0.5 s.
  modbus_set_indication_timeout(listener->ctx, 0, 500000);
  modbus_set_byte_timeout(listener->ctx, 0, 500000);
  listener->endpoint.kind = "modbus-tcp";
  listener->endpoint.address = host + ":" + std::to_string(bound_port);
  listener->endpoint.port = bound_port;
  for (SimAxis* axis : axes) listener->endpoint.units.push_back(axis->unit());
  Listener& l = *listener;
  l.thread = std::thread([this, &l] { serve_tcp(l, clock_, faults_, options_, stopping_); });
  std::lock_guard lock(mutex_);
  listeners_.push_back(std::move(listener));
  return bound_port;
}

std::string ModbusServer::add_rtu(SimAxis& axis, int baud) {
  RtuLineSettings line;
  line.baud = baud;
  return add_rtu_line({&axis}, line);
}

std::string ModbusServer::add_rtu_line(const std::vector<SimAxis*>& axes, const RtuLineSettings& line) {
  if (stopping_.load()) throw std::runtime_error("Modbus server is stopped");
  if (axes.empty()) throw std::runtime_error("a Modbus RTU line needs at least one axis");
  for (std::size_t i = 0; i < axes.size(); ++i)
    for (std::size_t j = i + 1; j < axes.size(); ++j)
      if (axes[i]->unit() == axes[j]->unit())
        throw std::runtime_error("axes " + axes[i]->name() + " and " + axes[j]->name() + " share unit id " +
                                 std::to_string(axes[i]->unit()) + " on one RTU line: give each axis its own unit");
  auto listener = std::make_unique<Listener>();
  listener->tcp = false;
  listener->line = line;
  if (listener->line.baud <= 0) listener->line.baud = options_.rtu_baud;
  if (listener->line.baud <= 0) throw std::runtime_error("RTU baud must be > 0");
  listener->baud = listener->line.baud;
  listener->axes = axes;
  listener->master_fd = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (listener->master_fd < 0) throw std::runtime_error(errno_text("posix_openpt"));
  char name[128];
  if (::grantpt(listener->master_fd) != 0 || ::unlockpt(listener->master_fd) != 0 ||
      ::ptsname_r(listener->master_fd, name, sizeof name) != 0)
    throw std::runtime_error(errno_text("pty setup"));
  // Hold the client end open: with no slave open, reads on the master fail with EIO; and raw
  // mode at the line's settings, so no echo or line editing touches the frames and a master that
  // opens the port without setting it is heard.
  listener->slave_fd = ::open(name, O_RDWR | O_NOCTTY | O_CLOEXEC);
  if (listener->slave_fd < 0) throw std::runtime_error(errno_text(std::string("open ") + name));
  termios tio{};
  if (::tcgetattr(listener->slave_fd, &tio) == 0) {
    ::cfmakeraw(&tio);
    static const std::pair<int, speed_t> speeds[] = {
        {1200, B1200},   {2400, B2400},     {4800, B4800},     {9600, B9600},     {19200, B19200},
        {38400, B38400}, {57600, B57600},   {115200, B115200}, {230400, B230400}, {460800, B460800},
        {500000, B500000}, {921600, B921600}, {1000000, B1000000}};
    for (const auto& [baud, code] : speeds)
      if (baud == listener->line.baud) ::cfsetspeed(&tio, code);
    if (listener->line.stop_bits == 2) tio.c_cflag |= CSTOPB;
    else tio.c_cflag &= ~static_cast<tcflag_t>(CSTOPB);
    ::tcsetattr(listener->slave_fd, TCSANOW, &tio);
  }
  if (::tcgetattr(listener->master_fd, &tio) == 0) {
    ::cfmakeraw(&tio);
    ::tcsetattr(listener->master_fd, TCSANOW, &tio);
  }
  listener->endpoint.kind = "modbus-rtu";
  listener->endpoint.address = name;
  listener->endpoint.baud = listener->line.baud;
  for (SimAxis* axis : axes) listener->endpoint.units.push_back(axis->unit());
  Listener& l = *listener;
  l.thread = std::thread([this, &l] { serve_rtu(l, clock_, faults_, options_, stopping_); });
  std::lock_guard lock(mutex_);
  listeners_.push_back(std::move(listener));
  return name;
}

void ModbusServer::stop() {
  stopping_.store(true);
  std::vector<std::unique_ptr<Listener>> listeners;
  {
    std::lock_guard lock(mutex_);
    listeners.swap(listeners_);
  }
  for (auto& listener : listeners)
    if (listener->thread.joinable()) listener->thread.join();
  // Listener destructors close every socket and pty.
}

std::vector<ModbusEndpoint> ModbusServer::endpoints() const {
  std::lock_guard lock(mutex_);
  std::vector<ModbusEndpoint> out;
  for (const auto& listener : listeners_) out.push_back(listener->endpoint);
  return out;
}

ModbusServerStats ModbusServer::stats() const {
  std::lock_guard lock(mutex_);
  ModbusServerStats out;
  for (const auto& l : listeners_) {
    out.requests += l->requests;
    out.replies += l->replies;
    out.exceptions += l->exceptions;
    out.faults += l->faults;
    out.connections += l->connections;
    out.bad_frames += l->bad_frames;
    out.unheard += l->unheard;
  }
  return out;
}

}  // namespace gonio::sim
