// Line framing shared by the byte-stream transports (serial port, raw TCP): a receive buffer that
// yields one line at a time and refuses to grow without bound.
#pragma once

#include <cstddef>
#include <optional>
#include <string>

#include "gonio/drivers/result.hpp"

namespace gonio::drivers::detail {

inline constexpr std::size_t kMaxLine = 65536;

// The next complete line, or nullopt. A line ends at the terminator's last byte ("\n" for LF and
// CRLF, "\r" for CR and LFCR); CR and LF bytes at either end of it are dropped, so the other half of
// a two-byte terminator (or a meter set to CRLF where the rig says LF) leaves no stray byte, and
// empty lines are skipped.
inline std::optional<std::string> take_line(std::string& buffer, const std::string& terminator) {
  const char last = terminator.empty() ? '\n' : terminator.back();
  while (true) {
    const auto end = buffer.find(last);
    if (end == std::string::npos) return std::nullopt;
    std::string line = buffer.substr(0, end);
    buffer.erase(0, end + 1);
    const auto first = line.find_first_not_of("\r\n");
    if (first == std::string::npos) continue;  // an empty line
    line.erase(0, first);
    line.erase(line.find_last_not_of("\r\n") + 1);
    return line;
  }
}

// "LF", "CR", "CRLF", "LFCR": the terminator as the rig file and the meter's menu name it.
inline std::string terminator_name(const std::string& terminator) {
  std::string out;
  for (const char c : terminator) out += c == '\r' ? "CR" : c == '\n' ? "LF" : "?";
  return out;
}

// What a timeout with bytes but no terminator says about them.
inline std::string unterminated(std::size_t bytes, const std::string& terminator) {
  return " (" + std::to_string(bytes) + " bytes without the line terminator " + terminator_name(terminator) +
         ": a truncated reply, or the meter ends its lines otherwise than [detector] terminator says)";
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
