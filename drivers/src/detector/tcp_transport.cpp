// Raw TCP line transport. errno is translated once, here, where each call is made.
#include "gonio/drivers/tcp_transport.hpp"
#include "line_framing.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstring>

namespace gonio::drivers {
namespace {

DeviceError errno_error(ErrorKind kind, bool retryable, int error_number, std::string message) {
  DeviceError error;
  error.kind = kind;
  error.retryable = retryable;
  error.native_code = error_number;
  error.native_text = std::strerror(error_number);
  error.message = std::move(message);
  return error;
}

int remaining_ms(std::chrono::steady_clock::time_point deadline) {
  const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
      deadline - std::chrono::steady_clock::now()).count();
  return left < 0 ? 0 : static_cast<int>(left);
}

}  // namespace

Result<TcpTransportOptions> parse_tcp_endpoint(const std::string& endpoint) {
  const auto colon = endpoint.rfind(':');
  DeviceError error;
  error.kind = ErrorKind::invalid_argument;
  error.message = "tcp endpoint \"" + endpoint + "\" is not host:port (e.g. 127.0.0.1:5025)";
  if (colon == std::string::npos || colon == 0 || colon + 1 == endpoint.size()) return error;
  TcpTransportOptions options;
  options.host = endpoint.substr(0, colon);
  const std::string port = endpoint.substr(colon + 1);
  if (port.find_first_not_of("0123456789") != std::string::npos || port.size() > 5) return error;
  options.port = std::stoi(port);
  if (options.port < 1 || options.port > 65535) return error;
  return options;
}

TcpTransport::TcpTransport(TcpTransportOptions options) : options_(std::move(options)) {}
TcpTransport::~TcpTransport() { close(); }

std::string TcpTransport::describe() const {
  return "tcp " + options_.host + ":" + std::to_string(options_.port);
}

void TcpTransport::close() {
  if (fd_ >= 0) ::close(fd_);
  fd_ = -1;
  buffer_.clear();
}

DeviceError TcpTransport::lost(const char* what, int error_number) {
  close();
  return errno_error(ErrorKind::disconnected, true, error_number,
                     describe() + ": " + what + "; the next command reconnects");
}

Status TcpTransport::connect() {
  close();
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  const std::string port = std::to_string(options_.port);
  if (const int rc = ::getaddrinfo(options_.host.c_str(), port.c_str(), &hints, &found); rc != 0) {
    DeviceError error;
    error.kind = ErrorKind::invalid_argument;
    error.native_code = rc;
    error.native_text = ::gai_strerror(rc);
    error.message = describe() + ": cannot resolve the host; check [detector].endpoint";
    return error;
  }
  int last_errno = ECONNREFUSED;
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(options_.connect_timeout));
  for (addrinfo* a = found; a != nullptr; a = a->ai_next) {
    const int fd = ::socket(a->ai_family, a->ai_socktype | SOCK_CLOEXEC | SOCK_NONBLOCK,
                            a->ai_protocol);
    if (fd < 0) {
      last_errno = errno;
      continue;
    }
    int rc = ::connect(fd, a->ai_addr, a->ai_addrlen);
    if (rc != 0 && errno == EINPROGRESS) {
      pollfd p{fd, POLLOUT, 0};
      rc = ::poll(&p, 1, remaining_ms(deadline));
      if (rc == 0) {
        ::close(fd);
        ::freeaddrinfo(found);
        return errno_error(ErrorKind::timeout, true, ETIMEDOUT,
                           describe() + ": connect timed out; is the device server on?");
      }
      int so_error = 0;
      socklen_t length = sizeof so_error;
      ::getsockopt(fd, SOL_SOCKET, SO_ERROR, &so_error, &length);
      rc = so_error == 0 ? 0 : -1;
      errno = so_error;
    }
    if (rc == 0) {
      const int one = 1;
      ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);  // one short line per query
      fd_ = fd;
      break;
    }
    last_errno = errno;
    ::close(fd);
  }
  ::freeaddrinfo(found);
  if (fd_ < 0)
    return errno_error(ErrorKind::disconnected, true, last_errno,
                       describe() + ": cannot connect; is the device server on?");
  return ok_status();
}

Status TcpTransport::write_line(const std::string& line) {
  if (fd_ < 0) {
    if (Status s = connect(); !s) return s;
  }
  const std::string data = line + options_.terminator;
  std::size_t done = 0;
  while (done < data.size()) {
    const ssize_t n = ::send(fd_, data.data() + done, data.size() - done, MSG_NOSIGNAL);
    if (n < 0 && errno == EINTR) continue;
    if (n < 0 && errno == EAGAIN) {
      pollfd p{fd_, POLLOUT, 0};
      if (::poll(&p, 1, static_cast<int>(options_.connect_timeout * 1000)) == 0)
        return errno_error(ErrorKind::timeout, true, ETIMEDOUT, describe() + ": send blocked");
      continue;
    }
    if (n < 0) return lost("send failed", errno);
    done += static_cast<std::size_t>(n);
  }
  return ok_status();
}

Result<std::string> TcpTransport::read_line(double timeout_seconds) {
  if (fd_ < 0)
    return errno_error(ErrorKind::disconnected, true, ENOTCONN, describe() + ": not connected");
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(timeout_seconds));
  while (true) {
    if (auto line = detail::take_line(buffer_, options_.terminator)) return *line;
    pollfd p{fd_, POLLIN, 0};
    const int rc = ::poll(&p, 1, remaining_ms(deadline));
    if (rc < 0 && errno == EINTR) continue;
    if (rc < 0) return lost("poll failed", errno);
    if (rc == 0) {
      DeviceError error = errno_error(ErrorKind::timeout, true, ETIMEDOUT,
                                      describe() + ": no complete reply line in " +
                                          std::to_string(timeout_seconds) + " s");
      if (!buffer_.empty()) error.message += detail::unterminated(buffer_.size(), options_.terminator);
      return error;
    }
    char chunk[512];
    const ssize_t n = ::recv(fd_, chunk, sizeof chunk, 0);
    if (n < 0 && (errno == EINTR || errno == EAGAIN)) continue;
    if (n < 0) return lost("receive failed", errno);
    if (n == 0) return lost("the device server closed the connection", ECONNRESET);
    if (auto error = detail::append_received(buffer_, chunk, static_cast<std::size_t>(n), describe()))
      return *error;
  }
}

Status TcpTransport::clear() {
  buffer_.clear();
  if (fd_ < 0) return ok_status();
  char chunk[512];
  while (true) {
    const ssize_t n = ::recv(fd_, chunk, sizeof chunk, MSG_DONTWAIT);
    if (n > 0) continue;
    if (n == 0) return lost("the device server closed the connection", ECONNRESET);
    if (errno == EAGAIN || errno == EINTR) return ok_status();
    return lost("receive failed", errno);
  }
}

}  // namespace gonio::drivers
