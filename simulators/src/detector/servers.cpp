// The simulated detector's wire ends: a TCP server and a pty. Each runs one poll loop on its own
// thread; a self-pipe wakes it for stop(). Commands are lines ended by CR or LF (a meter set to
// CRLF or LFCR sends both); replies end with the instrument's terminator.
#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <termios.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <stdexcept>

#include "gonio/sim/detector.hpp"

namespace gonio::sim {
namespace {

std::runtime_error errno_error(const std::string& what) {
  return std::runtime_error(what + ": " + std::strerror(errno));
}

bool write_all(int fd, const std::string& data) {
  std::size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::write(fd, data.data() + done, data.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && errno == EAGAIN) {
      pollfd p{fd, POLLOUT, 0};
      ::poll(&p, 1, 100);
      continue;
    }
    if (n <= 0) return false;
    done += static_cast<std::size_t>(n);
  }
  return true;
}

// Splits input into lines at CR or LF; returns the complete, non-empty ones.
std::vector<std::string> take_lines(std::string& buffer) {
  std::vector<std::string> lines;
  std::size_t start = 0;
  for (std::size_t end; (end = buffer.find_first_of("\r\n", start)) != std::string::npos; start = end + 1)
    if (end > start) lines.push_back(buffer.substr(start, end - start));
  buffer.erase(0, start);
  if (buffer.size() > 4096) buffer.clear();  // a line this long is noise, not a command
  return lines;
}

struct WakePipe {
  int fds[2] = {-1, -1};
  WakePipe() {
    if (::pipe2(fds, O_CLOEXEC | O_NONBLOCK) != 0) throw errno_error("detector server: pipe");
  }
  ~WakePipe() {
    ::close(fds[0]);
    ::close(fds[1]);
  }
  void wake() const {
    const char byte = 1;
    [[maybe_unused]] ssize_t n = ::write(fds[1], &byte, 1);
  }
};

// Waits `wall_seconds` unless woken; returns false when woken (stop requested).
bool wait_unless_woken(const WakePipe& pipe, double wall_seconds) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(wall_seconds);
  while (true) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        end - std::chrono::steady_clock::now()).count();
    if (left <= 0) return true;
    pollfd p{pipe.fds[0], POLLIN, 0};
    if (::poll(&p, 1, static_cast<int>(left)) > 0) return false;
  }
}

// Sends one reply as the SimReply says; false when the line must be dropped (disconnect). A
// power cycle leaves the line up and quiet (SimDetector answers nothing while it boots).
bool deliver(int fd, const SimReply& reply, const std::string& terminator) {
  switch (reply.action) {
    case SimReply::Action::none: return true;
    case SimReply::Action::send: return write_all(fd, reply.text + terminator);
    case SimReply::Action::send_truncated: return write_all(fd, reply.text);
    case SimReply::Action::disconnect: return false;
    case SimReply::Action::power_cycle: return true;
  }
  return true;
}

}  // namespace

// ---------------------------------------------------------------------------------------------
struct DetectorTcpServer::Impl {
  SimDetector& detector;
  WakePipe wake;
  std::thread thread;
  std::atomic<bool> stopping{false};
  int listener = -1;
  sockaddr_in address{};
  struct Client { int fd; std::string buffer; };
  std::vector<Client> clients;

  explicit Impl(SimDetector& d) : detector(d) {}

  void open_listener() {
    listener = ::socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (listener < 0) throw errno_error("detector tcp server: socket");
    const int one = 1;
    ::setsockopt(listener, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (::bind(listener, reinterpret_cast<const sockaddr*>(&address), sizeof address) != 0 ||
        ::listen(listener, 8) != 0) {
      const int saved = errno;
      ::close(listener);
      listener = -1;
      errno = saved;
      char text[INET_ADDRSTRLEN] = {};
      ::inet_ntop(AF_INET, &address.sin_addr, text, sizeof text);
      throw errno_error(std::string("detector tcp server: cannot listen on ") + text + ":" +
                        std::to_string(ntohs(address.sin_port)));
    }
  }

  void close_all() {
    for (Client& c : clients) ::close(c.fd);
    clients.clear();
    if (listener >= 0) ::close(listener);
    listener = -1;
  }

  void run() {
    while (!stopping) {
      std::vector<pollfd> fds;
      fds.push_back({wake.fds[0], POLLIN, 0});
      fds.push_back({listener, POLLIN, 0});
      for (const Client& c : clients) fds.push_back({c.fd, POLLIN, 0});
      if (::poll(fds.data(), fds.size(), -1) < 0) {
        if (errno == EINTR) continue;
        break;
      }
      if (fds[0].revents) break;
      if (fds[1].revents & POLLIN) {
        const int fd = ::accept4(listener, nullptr, nullptr, SOCK_CLOEXEC);
        if (fd >= 0) {
          const int one = 1;
          ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
          clients.push_back({fd, {}});
        }
      }
      double down_seconds = -1;
      for (std::size_t i = 0; i < clients.size() && down_seconds < 0;) {
        Client& c = clients[i];
        const pollfd& p = fds[i + 2 < fds.size() ? i + 2 : 0];
        bool drop = false;
        if (i + 2 < fds.size() && p.fd == c.fd && (p.revents & (POLLIN | POLLHUP | POLLERR))) {
          char chunk[1024];
          const ssize_t n = ::read(c.fd, chunk, sizeof chunk);
          if (n <= 0) {
            drop = true;
          } else {
            c.buffer.append(chunk, static_cast<std::size_t>(n));
            for (const std::string& line : take_lines(c.buffer)) {
              const SimReply reply = detector.respond(line);
              if (reply.action == SimReply::Action::disconnect) {
                down_seconds = reply.down_seconds;
                break;
              }
              if (!deliver(c.fd, reply, detector.config().terminator)) { drop = true; break; }
            }
          }
        }
        if (drop) {
          ::close(c.fd);
          clients.erase(clients.begin() + static_cast<std::ptrdiff_t>(i));
          fds.erase(fds.begin() + static_cast<std::ptrdiff_t>(i + 2));
        } else {
          ++i;
        }
      }
      if (down_seconds >= 0) {
        // The device server lost its serial line: every connection closes, the port refuses.
        close_all();
        if (!wait_unless_woken(wake, down_seconds / detector.clock().time_scale())) break;
        try {
          open_listener();
        } catch (const std::exception&) {
          break;  // the port was taken while we were down: nothing sensible left to serve
        }
      }
    }
    close_all();
  }
};

DetectorTcpServer::DetectorTcpServer(SimDetector& detector)
    : impl_(std::make_unique<Impl>(detector)) {}
DetectorTcpServer::~DetectorTcpServer() { stop(); }

int DetectorTcpServer::start(const std::string& host, int port) {
  if (port < 0 || port > 65535) throw std::runtime_error("detector tcp server: bad port");
  impl_->address.sin_family = AF_INET;
  impl_->address.sin_port = htons(static_cast<std::uint16_t>(port));
  if (::inet_pton(AF_INET, host.c_str(), &impl_->address.sin_addr) != 1)
    throw std::runtime_error("detector tcp server: '" + host + "' is not an IPv4 address");
  impl_->open_listener();
  socklen_t length = sizeof impl_->address;
  ::getsockname(impl_->listener, reinterpret_cast<sockaddr*>(&impl_->address), &length);
  port_ = ntohs(impl_->address.sin_port);
  impl_->thread = std::thread([this] { impl_->run(); });
  return port_;
}

void DetectorTcpServer::stop() {
  if (!impl_ || !impl_->thread.joinable()) return;
  impl_->stopping = true;
  impl_->wake.wake();
  impl_->thread.join();
}

// ---------------------------------------------------------------------------------------------
struct DetectorPtyServer::Impl {
  SimDetector& detector;
  WakePipe wake;
  std::thread thread;
  std::atomic<bool> stopping{false};
  int master = -1;
  int own_slave = -1;  // kept open so the master never sees a hang-up between client sessions
  std::string link;
  mutable std::mutex mutex;
  std::string slave;

  explicit Impl(SimDetector& d) : detector(d) {}

  void open_pty() {
    const int fd = ::posix_openpt(O_RDWR | O_NOCTTY | O_CLOEXEC);
    if (fd < 0) throw errno_error("detector pty: posix_openpt");
    if (::grantpt(fd) != 0 || ::unlockpt(fd) != 0) {
      ::close(fd);
      throw errno_error("detector pty: grantpt/unlockpt");
    }
    char name[128];
    if (::ptsname_r(fd, name, sizeof name) != 0) {
      ::close(fd);
      throw errno_error("detector pty: ptsname");
    }
    const int s = ::open(name, O_RDWR | O_NOCTTY | O_CLOEXEC);
    if (s < 0) {
      ::close(fd);
      throw errno_error(std::string("detector pty: open ") + name);
    }
    termios tio{};
    ::tcgetattr(s, &tio);
    ::cfmakeraw(&tio);  // no echo, no line discipline: bytes through as on a wire
    ::tcsetattr(s, TCSANOW, &tio);
    {
      std::lock_guard<std::mutex> lock(mutex);
      master = fd;
      own_slave = s;
      slave = name;
    }
    if (!link.empty()) {
      // Atomic replace, so a client never sees the link missing while the line is up.
      const std::string temporary = link + ".new";
      std::filesystem::remove(temporary);
      std::filesystem::create_symlink(name, temporary);
      std::filesystem::rename(temporary, link);
    }
  }

  void close_pty() {
    std::lock_guard<std::mutex> lock(mutex);
    if (master >= 0) ::close(master);
    if (own_slave >= 0) ::close(own_slave);
    master = own_slave = -1;
  }

  void run() {
    std::string buffer;
    while (!stopping) {
      pollfd fds[2] = {{wake.fds[0], POLLIN, 0}, {master, POLLIN, 0}};
      if (::poll(fds, 2, -1) < 0) {
        if (errno == EINTR) continue;
        break;
      }
      if (fds[0].revents) break;
      if (!(fds[1].revents & POLLIN)) continue;
      char chunk[1024];
      const ssize_t n = ::read(master, chunk, sizeof chunk);
      if (n <= 0) continue;
      buffer.append(chunk, static_cast<std::size_t>(n));
      double down_seconds = -1;
      for (const std::string& line : take_lines(buffer)) {
        const SimReply reply = detector.respond(line);
        if (reply.action == SimReply::Action::disconnect) {
          down_seconds = reply.down_seconds;
          break;
        }
        deliver(master, reply, detector.config().terminator);
      }
      if (down_seconds >= 0) {
        // Hang up: the pty goes away with its /dev/pts entry; a new one appears later.
        buffer.clear();
        if (!link.empty()) std::filesystem::remove(link);
        close_pty();
        if (!wait_unless_woken(wake, down_seconds / detector.clock().time_scale())) break;
        try {
          open_pty();
        } catch (const std::exception&) {
          break;
        }
      }
    }
  }
};

DetectorPtyServer::DetectorPtyServer(SimDetector& detector)
    : impl_(std::make_unique<Impl>(detector)) {}
DetectorPtyServer::~DetectorPtyServer() { stop(); }

std::string DetectorPtyServer::start(const std::string& link_path) {
  impl_->link = link_path;
  impl_->open_pty();
  impl_->thread = std::thread([this] { impl_->run(); });
  return slave_path();
}

void DetectorPtyServer::stop() {
  if (!impl_ || !impl_->thread.joinable()) return;
  impl_->stopping = true;
  impl_->wake.wake();
  impl_->thread.join();
  impl_->close_pty();
  if (!impl_->link.empty()) {
    std::error_code ignored;
    std::filesystem::remove(impl_->link, ignored);
  }
}

std::string DetectorPtyServer::slave_path() const {
  std::lock_guard<std::mutex> lock(impl_->mutex);
  return impl_->slave;
}

}  // namespace gonio::sim
