#pragma once
namespace gonio::protocol {
inline constexpr const char* kSoftwareVersion = "0.1.0";
inline constexpr int kApiVersion = 1;
}  // namespace gonio::protocol
