// Text helpers shared by the meter dialects: errors with the reply quoted, the strict decimal
// number, field splitting and the settle wait.
#pragma once

#include <charconv>
#include <cstdio>
#include <cstdlib>
#include <chrono>
#include <cmath>
#include <string>
#include <string_view>
#include <thread>
#include <vector>

#include "gonio/drivers/result.hpp"

namespace gonio::drivers::detail {

inline DeviceError make_error(ErrorKind kind, bool retryable, std::string message) {
  DeviceError error;
  error.kind = kind;
  error.retryable = retryable;
  error.message = std::move(message);
  return error;
}

// Replies are quoted in messages with control bytes escaped, so a garbled reply stays readable.
inline std::string quoted(std::string_view text) {
  std::string out = "\"";
  for (const char c : text.substr(0, 80)) {
    const auto byte = static_cast<unsigned char>(c);
    if (byte < 0x20 || byte > 0x7e) {
      static const char digits[] = "0123456789abcdef";
      out += "\\x";
      out += digits[byte >> 4];
      out += digits[byte & 15];
    } else {
      out += c;
    }
  }
  if (text.size() > 80) out += "...";
  return out + "\"";
}

inline DeviceError bad_reply(std::string_view reply, const std::string& what) {
  return make_error(ErrorKind::protocol, true, "detector reply " + quoted(reply) + " is not valid: " + what);
}

// A decimal floating-point number spanning the whole field (strtod would accept blanks, hex,
// "inf" and "nan"; a meter never sends those).
inline bool parse_decimal(std::string_view field, double& out) {
  if (field.empty() || field.size() > 40) return false;
  for (const char c : field) {
    if (!((c >= '0' && c <= '9') || c == '.' || c == 'e' || c == 'E' || c == '+' || c == '-')) return false;
  }
  const char* first = field.data();
  const char* last = first + field.size();
  if (*first == '+') {  // from_chars rejects a leading '+'...
    ++first;
    // ...but would take the '-' after it: "+-1" is not a number (found by fuzz_detector_reply).
    if (first != last && *first == '-') return false;
  }
  if (first == last) return false;
  const auto [end, error] = std::from_chars(first, last, out, std::chars_format::general);
  return error == std::errc() && end == last && std::isfinite(out);
}

inline std::vector<std::string_view> split(std::string_view text, char separator) {
  std::vector<std::string_view> fields;
  std::size_t start = 0;
  while (true) {
    const std::size_t end = text.find(separator, start);
    fields.push_back(text.substr(start, end == std::string_view::npos ? end : end - start));
    if (end == std::string_view::npos) return fields;
    start = end + 1;
  }
}

inline std::string_view trim(std::string_view text) {
  while (!text.empty() && (text.front() == ' ' || text.front() == '\t')) text.remove_prefix(1);
  while (!text.empty() && (text.back() == ' ' || text.back() == '\t')) text.remove_suffix(1);
  return text;
}

inline void wait_seconds(double seconds) {
  if (seconds > 0) std::this_thread::sleep_for(std::chrono::duration<double>(seconds));
}

// A number for a command argument: the shortest that reads back the same ("2e-09", "633", "0.5").
inline std::string argument(double value) {
  char text[40];
  for (int digits = 6; digits <= 17; ++digits) {
    std::snprintf(text, sizeof text, "%.*g", digits, value);
    if (std::strtod(text, nullptr) == value) break;
  }
  return text;
}

}  // namespace gonio::drivers::detail
