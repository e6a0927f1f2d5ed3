// Line framing shared by the byte-stream transports (serial port, raw TCP): a receive buffer that
// yields one line at a time and refuses to grow without bound.
#pragma once

#include <cstddef>
#include <optional>
#include <string>

#include "gonio/drivers/result.hpp"

namespace gonio::drivers::detail {

inline constexpr std::size_t kMaxLine = 65536;

// The next complete line (terminator removed, a trailing '\r' too), or nullopt.
inline std::optional<std::string> take_line(std::string& buffer, char terminator) {
  const auto end = buffer.find(terminator);
  if (end == std::string::npos) return std::nullopt;
  std::string line = buffer.substr(0, end);
  buffer.erase(0, end + 1);
  if (!line.empty() && line.back() == '\r') line.pop_back();
  return line;
}

// Appends received bytes; a device that sends 64 KiB without a terminator is talking garbage.
inline std::optional<DeviceError> append_received(std::string& buffer, const char* data, std::size_t n,
                                                  const std::string& where) {
  buffer.append(data, n);
  if (buffer.size() <= kMaxLine) return std::nullopt;
  buffer.clear();
  DeviceError error;
  error.kind = ErrorKind::protocol;
  error.retryable = true;
  error.message = where + ": 64 KiB without a line terminator";
  return error;
}

}  // namespace gonio::drivers::detail
