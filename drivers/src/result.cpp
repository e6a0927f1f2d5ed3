#include "gonio/drivers/result.hpp"

namespace gonio::drivers {

const char* to_string(ErrorKind kind) {
  switch (kind) {
    case ErrorKind::timeout: return "timeout";
    case ErrorKind::crc: return "crc";
    case ErrorKind::exception: return "exception";
    case ErrorKind::disconnected: return "disconnected";
    case ErrorKind::protocol: return "protocol";
    case ErrorKind::device_fault: return "device_fault";
    case ErrorKind::not_homed: return "not_homed";
    case ErrorKind::invalid_argument: return "invalid_argument";
    case ErrorKind::io: return "io";
  }
  return "unknown";
}

std::string DeviceError::describe() const {
  std::string out = message;
  if (!native_text.empty() || native_code != 0) {
    out += " (" + native_text + ", code " + std::to_string(native_code) + ")";
  }
  return out;
}

}  // namespace gonio::drivers
