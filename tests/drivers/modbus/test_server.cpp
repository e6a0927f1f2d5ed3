#include "test_server.hpp"

#include <fcntl.h>
#include <modbus.h>
#include <netinet/in.h>
#include <poll.h>
#include <netinet/tcp.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <arpa/inet.h>

#include <stdexcept>

namespace gonio::test {

namespace {
constexpr int kRegisters = 105;  // 0..104: the gonio-default table
modbus_t* as_ctx(void* p) { return static_cast<modbus_t*>(p); }

std::uint16_t crc16(const std::uint8_t* data, std::size_t n) {
  std::uint16_t crc = 0xFFFF;
  for (std::size_t i = 0; i < n; ++i) {
    crc = static_cast<std::uint16_t>(crc ^ data[i]);
    for (int b = 0; b < 8; ++b) {
      crc = (crc & 1) ? static_cast<std::uint16_t>((crc >> 1) ^ 0xA001) : static_cast<std::uint16_t>(crc >> 1);
    }
  }
  return crc;
}
}  // namespace

struct TestModbusServer::Unit {
  modbus_mapping_t* map = nullptr;
  int ticks_left = 0;
  bool homing = false;
  bool stall_next = false;
  ~Unit() { modbus_mapping_free(map); }
  std::uint16_t& r(int a) { return map->tab_registers[a]; }
  std::int32_t get32(int a) {
    return static_cast<std::int32_t>((static_cast<std::uint32_t>(r(a)) << 16) | r(a + 1));
  }
  void set32(int a, std::int32_t v) {
    const auto u = static_cast<std::uint32_t>(v);
    r(a) = static_cast<std::uint16_t>(u >> 16);
    r(a + 1) = static_cast<std::uint16_t>(u & 0xFFFF);
  }
};

std::unique_ptr<TestModbusServer> TestModbusServer::tcp(std::vector<int> units) {
  std::unique_ptr<TestModbusServer> s(new TestModbusServer());
  s->is_tcp_ = true;
  modbus_t* ctx = modbus_new_tcp("127.0.0.1", 0);
  if (!ctx) throw std::runtime_error("modbus_new_tcp failed");
  s->ctx_ = ctx;
  s->listen_fd_ = modbus_tcp_listen(ctx, 4);
  if (s->listen_fd_ < 0) throw std::runtime_error(std::string("listen: ") + modbus_strerror(errno));
  sockaddr_in addr{};
  socklen_t len = sizeof addr;
  getsockname(s->listen_fd_, reinterpret_cast<sockaddr*>(&addr), &len);
  s->port_ = ntohs(addr.sin_port);
  for (int u : units) s->units_[u] = make_unit();
  s->thread_ = std::thread([p = s.get()] { p->run(); });
  return s;
}

std::unique_ptr<TestModbusServer> TestModbusServer::rtu(int unit) {
  std::unique_ptr<TestModbusServer> s(new TestModbusServer());
  s->is_tcp_ = false;
  s->master_fd_ = posix_openpt(O_RDWR | O_NOCTTY);
  if (s->master_fd_ < 0 || grantpt(s->master_fd_) != 0 || unlockpt(s->master_fd_) != 0) {
    throw std::runtime_error("posix_openpt failed");
  }
  s->device_ = ptsname(s->master_fd_);
  // Held open so the pty never hangs up while the driver closes and reopens its end.
  s->slave_keep_fd_ = open(s->device_.c_str(), O_RDWR | O_NOCTTY);
  termios tio{};
  tcgetattr(s->slave_keep_fd_, &tio);
  cfmakeraw(&tio);
  tcsetattr(s->slave_keep_fd_, TCSANOW, &tio);
  modbus_t* ctx = modbus_new_rtu(s->device_.c_str(), 115200, 'N', 8, 1);
  if (!ctx) throw std::runtime_error("modbus_new_rtu failed");
  s->ctx_ = ctx;
  modbus_set_slave(ctx, unit);
  modbus_set_socket(ctx, s->master_fd_);
  s->units_[unit] = make_unit();
  s->thread_ = std::thread([p = s.get()] { p->run(); });
  return s;
}

std::unique_ptr<TestModbusServer::Unit> TestModbusServer::make_unit() {
  auto u = std::make_unique<TestModbusServer::Unit>();
  u->map = modbus_mapping_new(0, 0, kRegisters, 0);
  const char* ident = "GOAX-100";
  for (int i = 0; i < 4; ++i) {
    u->r(100 + i) = static_cast<std::uint16_t>((ident[2 * i] << 8) | ident[2 * i + 1]);
  }
  u->r(104) = 103;
  u->r(1) = 1u << 1;  // in position at 0
  return u;
}

TestModbusServer::~TestModbusServer() {
  stop_ = true;
  if (thread_.joinable()) thread_.join();
  if (client_fd_ >= 0) ::close(client_fd_);
  if (listen_fd_ >= 0) ::close(listen_fd_);
  if (ctx_) {
    modbus_set_socket(as_ctx(ctx_), -1);
    modbus_free(as_ctx(ctx_));
  }
  if (slave_keep_fd_ >= 0) ::close(slave_keep_fd_);
  if (master_fd_ >= 0) ::close(master_fd_);
}

void TestModbusServer::push_faults(std::vector<ScriptedFault> faults) {
  std::lock_guard lock(mutex_);
  for (auto& f : faults) faults_.push_back(f);
}

void TestModbusServer::stall_next_move(int unit) {
  std::lock_guard lock(mutex_);
  units_.at(unit)->stall_next = true;
}

void TestModbusServer::reboot(int unit) {
  std::lock_guard lock(mutex_);
  Unit& u = *units_.at(unit);
  u.set32(4, 0);
  u.set32(2, 0);
  u.ticks_left = 0;
  u.r(1) = (1u << 9) | (1u << 1);
}

std::uint16_t TestModbusServer::reg(int unit, int address) {
  std::lock_guard lock(mutex_);
  return units_.at(unit)->r(address);
}

void TestModbusServer::set_reg(int unit, int address, std::uint16_t value) {
  std::lock_guard lock(mutex_);
  units_.at(unit)->r(address) = value;
}

std::int32_t TestModbusServer::reg32(int unit, int address) {
  std::lock_guard lock(mutex_);
  return units_.at(unit)->get32(address);
}

std::vector<std::pair<int, std::int32_t>> TestModbusServer::move_log() {
  std::lock_guard lock(mutex_);
  return move_log_;
}

std::vector<Arrival> TestModbusServer::arrivals() {
  std::lock_guard lock(mutex_);
  return arrivals_;
}

bool TestModbusServer::wait_for(const std::function<bool(const std::vector<Arrival>&)>& done,
                                std::chrono::milliseconds timeout) {
  std::unique_lock lock(mutex_);
  return changed_.wait_for(lock, timeout, [&] { return done(arrivals_); });
}

void TestModbusServer::pause_listening() {
  std::unique_lock lock(mutex_);
  listen_command_ = 1;
  changed_.wait(lock, [&] { return listen_command_ == 0; });
}

void TestModbusServer::resume_listening() {
  std::unique_lock lock(mutex_);
  listen_command_ = 2;
  changed_.wait(lock, [&] { return listen_command_ == 0; });
}

// On the server thread, between requests.
void TestModbusServer::run_listen_command() {
  std::lock_guard lock(mutex_);
  if (listen_command_ == 1) {
    if (client_fd_ >= 0) ::close(client_fd_);
    client_fd_ = -1;
    modbus_set_socket(as_ctx(ctx_), -1);
    if (listen_fd_ >= 0) ::close(listen_fd_);
    listen_fd_ = -1;
  } else if (listen_command_ == 2 && listen_fd_ < 0) {
    listen_fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    const int one = 1;
    ::setsockopt(listen_fd_, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    sockaddr_in addr{};
    addr.sin_family = AF_INET;
    addr.sin_port = htons(static_cast<std::uint16_t>(port_));
    addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (::bind(listen_fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) != 0 ||
        ::listen(listen_fd_, 4) != 0) {
      throw std::runtime_error("test server: cannot listen again on its port");
    }
  }
  listen_command_ = 0;
  changed_.notify_all();
}

void TestModbusServer::tick(Unit& u) {
  if (!(u.r(1) & 1u)) return;
  if (--u.ticks_left > 0) return;
  std::uint16_t status = u.r(1);
  status = static_cast<std::uint16_t>(status & ~1u);
  if (u.stall_next && !u.homing) {
    u.stall_next = false;
    u.set32(4, (u.get32(4) + u.get32(2)) / 2);  // stops halfway
    status = static_cast<std::uint16_t>((status | (1u << 3) | (1u << 8)) & ~(1u << 1));
  } else if (u.homing) {
    u.set32(4, u.get32(10));
    status = static_cast<std::uint16_t>(status | (1u << 2) | (1u << 1));
  } else {
    u.set32(4, u.get32(2));
    status = static_cast<std::uint16_t>(status | (1u << 1));
  }
  u.homing = false;
  u.r(1) = status;
}

void TestModbusServer::apply_control(Unit& u, int unit_id, std::uint16_t code) {
  std::uint16_t& status = u.r(1);
  switch (code) {
    case 1:
      move_log_.emplace_back(unit_id, u.get32(2));
      status = static_cast<std::uint16_t>((status | 1u) & ~(1u << 1));
      u.ticks_left = ticks_per_move;
      u.homing = false;
      ++u.r(14);
      break;
    case 2:
      status = static_cast<std::uint16_t>((status | 1u) & ~((1u << 1) | (1u << 2)));
      u.ticks_left = ticks_per_move;
      u.homing = true;
      break;
    case 3:
    case 5:
      status = static_cast<std::uint16_t>(status & ~1u);
      if (u.get32(4) == u.get32(2)) status = static_cast<std::uint16_t>(status | (1u << 1));
      u.homing = false;
      break;
    case 4:
      status = static_cast<std::uint16_t>(status & ~((1u << 3) | (1u << 4) | (1u << 5) |
                                                     (1u << 6) | (1u << 8) | (1u << 9)));
      break;
    default: break;
  }
}

void TestModbusServer::reply_normally(Unit& u, int unit_id, const std::uint8_t* query, int length) {
  modbus_t* ctx = as_ctx(ctx_);
  const int header = modbus_get_header_length(ctx);
  const int function = query[header];
  const int address = (query[header + 1] << 8) | query[header + 2];
  if (function == 0x03) tick(u);
  modbus_reply(ctx, query, length, u.map);
  const bool touches_control = (function == 0x06 && address == 0) ||
                               (function == 0x10 && address == 0);
  if (touches_control) apply_control(u, unit_id, u.r(0));
}

void TestModbusServer::handle(const std::uint8_t* query, int length) {
  modbus_t* ctx = as_ctx(ctx_);
  ++requests_;
  const int header = modbus_get_header_length(ctx);
  const int unit_id = query[header - 1];
  const int function = query[header];
  const int address = (query[header + 1] << 8) | query[header + 2];
  const int count = function == 0x03 || function == 0x10 ? (query[header + 3] << 8) | query[header + 4] : 1;
  const int value = function == 0x06 ? (query[header + 3] << 8) | query[header + 4]
                    : function == 0x10 ? (query[header + 6] << 8) | query[header + 7]
                                       : count;

  std::unique_lock lock(mutex_);
  arrivals_.push_back({std::chrono::steady_clock::now(), unit_id, function, address, value});
  changed_.notify_all();  // the waiters look once this request's fault is picked (same lock)
  if (late_) {
    // The reply withheld from the request before this one goes out first.
    const std::vector<std::uint8_t> late = std::move(*late_);
    late_.reset();
    const int late_unit = late[static_cast<std::size_t>(header - 1)];
    if (auto lu = units_.find(late_unit); lu != units_.end()) {
      reply_normally(*lu->second, late_unit, late.data(), static_cast<int>(late.size()));
    }
  }
  std::optional<ScriptedFault> fault;
  for (auto f = faults_.begin(); f != faults_.end(); ++f) {
    if (f->function == 0 || f->function == function) {
      fault = *f;
      faults_.erase(f);
      ++faults_fired_;
      break;
    }
  }
  auto it = units_.find(unit_id);
  if (it == units_.end()) return;  // no such unit: silence, as on a bus
  Unit& u = *it->second;
  if (fault) {
    switch (fault->kind) {
      case ServerFault::timeout: return;
      case ServerFault::late:
        late_.emplace(query, query + length);
        return;
      case ServerFault::drop:
        if (is_tcp_ && client_fd_ >= 0) {
          ::close(client_fd_);
          client_fd_ = -1;
          modbus_set_socket(ctx, -1);
        }
        return;
      case ServerFault::exception:
        lock.unlock();
        modbus_reply_exception(ctx, query, static_cast<unsigned>(fault->code));
        return;
      case ServerFault::corrupt: {
        // A function-03 reply whose CRC (RTU) or transaction id (TCP) is wrong.
        std::vector<std::uint8_t> frame;
        if (is_tcp_) {
          const int tid = ((query[0] << 8) | query[1]) + 1;
          const int len = 3 + 2 * count;
          frame = {static_cast<std::uint8_t>(tid >> 8), static_cast<std::uint8_t>(tid), 0, 0,
                   static_cast<std::uint8_t>(len >> 8), static_cast<std::uint8_t>(len)};
        }
        frame.push_back(static_cast<std::uint8_t>(unit_id));
        frame.push_back(0x03);
        frame.push_back(static_cast<std::uint8_t>(2 * count));
        for (int i = 0; i < count && address + i < kRegisters; ++i) {
          frame.push_back(static_cast<std::uint8_t>(u.r(address + i) >> 8));
          frame.push_back(static_cast<std::uint8_t>(u.r(address + i)));
        }
        if (!is_tcp_) {
          const std::uint16_t crc = static_cast<std::uint16_t>(crc16(frame.data(), frame.size()) ^ 0x5A5A);
          frame.push_back(static_cast<std::uint8_t>(crc & 0xFF));
          frame.push_back(static_cast<std::uint8_t>(crc >> 8));
        }
        const int fd = is_tcp_ ? client_fd_ : master_fd_;
        if (::write(fd, frame.data(), frame.size()) < 0) return;
        return;
      }
    }
  }
  reply_normally(u, unit_id, query, length);
}

void TestModbusServer::run() {
  modbus_t* ctx = as_ctx(ctx_);
  modbus_set_indication_timeout(ctx, 1, 0);
  std::uint8_t query[MODBUS_TCP_MAX_ADU_LENGTH];
  while (!stop_) {
    if (is_tcp_) run_listen_command();
    pollfd fds[2];
    int n = 0;
    int listen_at = -1, data_at = -1;
    if (is_tcp_) {
      if (listen_fd_ >= 0) {
        listen_at = n;
        fds[n++] = {listen_fd_, POLLIN, 0};
      }
      if (client_fd_ >= 0) {
        data_at = n;
        fds[n++] = {client_fd_, POLLIN, 0};
      }
    } else {
      data_at = n;
      fds[n++] = {master_fd_, POLLIN, 0};
    }
    // Bounded wait so that the stop flag and listen commands are seen; readiness comes from poll.
    if (::poll(fds, static_cast<nfds_t>(n), 20) <= 0) continue;
    if (listen_at >= 0 && (fds[listen_at].revents & POLLIN)) {
      const int fd = ::accept(listen_fd_, nullptr, nullptr);
      if (fd >= 0) {
        // As a controller's stack (and gonio-sim) does: a late reply followed by the next one is
        // two small writes, which Nagle would hold for the client's delayed ACK (40 ms).
        const int nodelay = 1;
        ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &nodelay, sizeof nodelay);
        std::lock_guard lock(mutex_);
        if (client_fd_ >= 0) ::close(client_fd_);
        client_fd_ = fd;
        modbus_set_socket(ctx, fd);
        ++connections_;
      }
      continue;
    }
    if (data_at < 0 || !(fds[data_at].revents & (POLLIN | POLLHUP | POLLERR))) continue;
    const int rc = modbus_receive(ctx, query);
    if (rc > 0) {
      handle(query, rc);
    } else if (rc == -1 && is_tcp_) {
      std::lock_guard lock(mutex_);
      if (client_fd_ >= 0) ::close(client_fd_);
      client_fd_ = -1;
      modbus_set_socket(ctx, -1);
    } else if (rc == -1) {
      ++bad_frames_;
      modbus_flush(ctx);  // RTU: a bad frame; resynchronise
    }
  }
}

}  // namespace gonio::test
