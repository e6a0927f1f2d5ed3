// Device errors as values: every C library error is translated once, where the call is made,
// keeping the library's native code and text, and saying whether a retry can help.
#pragma once

#include <string>
#include <utility>
#include <variant>

namespace gonio::drivers {

enum class ErrorKind {
  timeout,         // no reply in time (retryable)
  crc,             // corrupted frame (retryable)
  exception,       // the device refused the request (Modbus exception reply)
  disconnected,    // the link went away (retryable by reconnecting)
  protocol,        // a reply we cannot parse: garbled or truncated
  device_fault,    // the device reports a fault: stall, following error, limit, overload
  not_homed,       // position cannot be trusted until the axis is homed
  invalid_argument,// the caller asked for something out of range (a programmer or config error)
  io,              // any other operating-system or library failure
};

const char* to_string(ErrorKind kind);

struct DeviceError {
  ErrorKind kind = ErrorKind::io;
  bool retryable = false;
  int native_code = 0;      // errno, libusb or libserialport code, Modbus exception code
  std::string native_text;  // the library's own text for native_code
  std::string message;      // what failed and what to do next, for the operator

  std::string describe() const;  // "message (native_text, code N)"
};

// Minimal expected<T, DeviceError>: C++20 has no std::expected.
template <class T>
class [[nodiscard]] Result {
 public:
  Result(T value) : v_(std::move(value)) {}
  Result(DeviceError error) : v_(std::move(error)) {}
  bool ok() const { return v_.index() == 0; }
  explicit operator bool() const { return ok(); }
  T& value() { return std::get<0>(v_); }
  const T& value() const { return std::get<0>(v_); }
  T* operator->() { return &value(); }
  const T* operator->() const { return &value(); }
  T& operator*() { return value(); }
  const T& operator*() const { return value(); }
  const DeviceError& error() const { return std::get<1>(v_); }

 private:
  std::variant<T, DeviceError> v_;
};

struct Ok {};
using Status = Result<Ok>;
inline Status ok_status() { return Ok{}; }

}  // namespace gonio::drivers
