// Serial line transport on libserialport. Every sp_* error is translated once, here, keeping
// sp_last_error_code/sp_last_error_message (the OS error behind SP_ERR_FAIL).
#include "gonio/drivers/serial_transport.hpp"
#include "line_framing.hpp"

#include <libserialport.h>

#include <algorithm>
#include <cerrno>
#include <chrono>
#include <climits>
#include <cstdlib>
#include <cstring>

namespace gonio::drivers {
namespace {

constexpr int read_slice_ms = 50;  // how often a waiting read checks that the line is alive

// The library's own text for the last failure; SP_ERR_FAIL carries the OS error.
DeviceError sp_error(sp_return code, ErrorKind kind, bool retryable, std::string message) {
  DeviceError error;
  error.kind = kind;
  error.retryable = retryable;
  if (code == SP_ERR_FAIL) {
    error.native_code = sp_last_error_code();
    char* text = sp_last_error_message();
    error.native_text = text != nullptr ? text : "";
    sp_free_error_message(text);
  } else {
    error.native_code = static_cast<int>(code);
    error.native_text = code == SP_ERR_ARG    ? "invalid argument"
                        : code == SP_ERR_MEM  ? "out of memory"
                        : code == SP_ERR_SUPP ? "not supported"
                                              : "libserialport error";
  }
  error.message = std::move(message);
  return error;
}

}  // namespace

Result<SerialTransportOptions> parse_serial_endpoint(const std::string& endpoint) {
  SerialTransportOptions options;
  const auto comma = endpoint.find(',');
  options.path = endpoint.substr(0, comma);
  if (options.path.empty() || options.path[0] != '/') {
    DeviceError error;
    error.kind = ErrorKind::invalid_argument;
    error.message = "serial endpoint \"" + endpoint + "\" is not /dev/PATH[,baud]";
    return error;
  }
  if (comma != std::string::npos) {
    const std::string baud = endpoint.substr(comma + 1);
    if (baud.empty() || baud.size() > 7 || baud.find_first_not_of("0123456789") != std::string::npos) {
      DeviceError error;
      error.kind = ErrorKind::invalid_argument;
      error.message = "serial endpoint \"" + endpoint + "\": baud \"" + baud + "\" is not a number";
      return error;
    }
    options.baud = std::stoi(baud);
  }
  return options;
}

SerialTransport::SerialTransport(SerialTransportOptions options) : options_(std::move(options)) {}
SerialTransport::~SerialTransport() { close(); }

std::string SerialTransport::describe() const {
  std::string out = "serial " + options_.path;
  if (!opened_path_.empty() && opened_path_ != options_.path) out += " (" + opened_path_ + ")";
  return out;
}

void SerialTransport::close() {
  if (port_ != nullptr) {
    sp_close(port_);
    sp_free_port(port_);
  }
  port_ = nullptr;
  buffer_.clear();
}

Status SerialTransport::open() {
  close();
  // libserialport looks the port up in /sys/class/tty/<name>: hand it the real device, not a
  // udev by-id symlink. Resolved on every open, so a re-created link is followed.
  char resolved[PATH_MAX];
  if (::realpath(options_.path.c_str(), resolved) == nullptr) {
    const int error_number = errno;
    DeviceError error;
    error.kind = ErrorKind::disconnected;
    error.retryable = true;
    error.native_code = error_number;
    error.native_text = std::strerror(error_number);
    error.message = "serial " + options_.path + ": device not present; is it plugged in?";
    return error;
  }
  opened_path_ = resolved;
  sp_port* port = nullptr;
  if (const sp_return rc = sp_get_port_by_name(resolved, &port); rc != SP_OK)
    return sp_error(rc, ErrorKind::disconnected, true,
                    describe() + ": libserialport does not know this port");
  if (const sp_return rc = sp_open(port, SP_MODE_READ_WRITE); rc != SP_OK) {
    DeviceError error = sp_error(rc, ErrorKind::disconnected, true, describe() + ": cannot open");
    sp_free_port(port);
    return error;
  }
  port_ = port;
  const struct {
    sp_return rc;
    const char* what;
  } steps[] = {
      {sp_set_baudrate(port_, options_.baud), "baud rate"},
      {sp_set_bits(port_, 8), "8 data bits"},
      {sp_set_parity(port_, SP_PARITY_NONE), "no parity"},
      {sp_set_stopbits(port_, 1), "1 stop bit"},
      {sp_set_flowcontrol(port_, SP_FLOWCONTROL_NONE), "no flow control"},
  };
  for (const auto& step : steps) {
    if (step.rc != SP_OK) {
      DeviceError error = sp_error(step.rc, ErrorKind::io, false,
                                   describe() + ": cannot set " + step.what);
      close();
      return error;
    }
  }
  return ok_status();
}

Status SerialTransport::write_line(const std::string& line) {
  if (port_ == nullptr) {
    if (Status s = open(); !s) return s;
  }
  const std::string data = line + options_.terminator;
  const auto timeout_ms = static_cast<unsigned>(options_.write_timeout * 1000);
  const int written = sp_blocking_write(port_, data.data(), data.size(), timeout_ms);
  if (written < 0) {
    DeviceError error = sp_error(static_cast<sp_return>(written), ErrorKind::disconnected, true,
                                 describe() + ": write failed, the line is down; "
                                              "the next command reopens it");
    close();
    return error;
  }
  if (static_cast<std::size_t>(written) != data.size()) {
    DeviceError error;
    error.kind = ErrorKind::timeout;
    error.retryable = true;
    error.message = describe() + ": wrote " + std::to_string(written) + " of " +
                    std::to_string(data.size()) + " bytes in time";
    return error;
  }
  return ok_status();
}

Result<std::string> SerialTransport::read_line(double timeout_seconds) {
  if (port_ == nullptr) {
    DeviceError error;
    error.kind = ErrorKind::disconnected;
    error.retryable = true;
    error.message = describe() + ": not open";
    return error;
  }
  const auto deadline = std::chrono::steady_clock::now() +
                        std::chrono::duration_cast<std::chrono::steady_clock::duration>(
                            std::chrono::duration<double>(timeout_seconds));
  while (true) {
    if (auto line = detail::take_line(buffer_, options_.terminator)) return *line;
    // Reads on a dead line return 0 like a timeout; sp_input_waiting reports the error.
    if (const int waiting = sp_input_waiting(port_); waiting < 0) {
      DeviceError error = sp_error(static_cast<sp_return>(waiting), ErrorKind::disconnected, true,
                                   describe() + ": the line is down; the next command reopens it");
      close();
      return error;
    }
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(
        deadline - std::chrono::steady_clock::now()).count();
    if (left <= 0) {
      DeviceError error;
      error.kind = ErrorKind::timeout;
      error.retryable = true;
      error.native_code = ETIMEDOUT;
      error.native_text = std::strerror(ETIMEDOUT);
      error.message = describe() + ": no complete reply line in " +
                      std::to_string(timeout_seconds) + " s";
      if (!buffer_.empty()) error.message += detail::unterminated(buffer_.size(), options_.terminator);
      return error;
    }
    char chunk[256];
    const auto slice = static_cast<unsigned>(std::min<long long>(left, read_slice_ms));
    const int n = sp_blocking_read_next(port_, chunk, sizeof chunk, slice);
    if (n < 0) {
      DeviceError error = sp_error(static_cast<sp_return>(n), ErrorKind::disconnected, true,
                                   describe() + ": read failed; the next command reopens it");
      close();
      return error;
    }
    if (auto error = detail::append_received(buffer_, chunk, static_cast<std::size_t>(n), describe()))
      return *error;
  }
}

Status SerialTransport::clear() {
  buffer_.clear();
  if (port_ == nullptr) return ok_status();
  if (const sp_return rc = sp_flush(port_, SP_BUF_INPUT); rc != SP_OK) {
    DeviceError error = sp_error(rc, ErrorKind::disconnected, true,
                                 describe() + ": cannot flush input, the line is down");
    close();
    return error;
  }
  return ok_status();
}

}  // namespace gonio::drivers
