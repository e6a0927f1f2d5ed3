// Raw TCP line transport, as a serial device server exposes a serial port (POSIX sockets).
// Connects lazily and again after a disconnect: the next write_line reconnects.
#pragma once

#include <string>

#include "gonio/drivers/detector.hpp"

namespace gonio::drivers {

struct TcpTransportOptions {
  std::string host = "127.0.0.1";
  int port = 5025;
  double connect_timeout = 2.0;  // seconds
  std::string terminator = "\n";  // what ends each line sent; replies end at its last byte
};

// "host:port" -> options; invalid_argument naming the text when it is not that.
Result<TcpTransportOptions> parse_tcp_endpoint(const std::string& endpoint);

class TcpTransport final : public LineTransport {
 public:
  explicit TcpTransport(TcpTransportOptions options);
  ~TcpTransport() override;
  TcpTransport(const TcpTransport&) = delete;
  TcpTransport& operator=(const TcpTransport&) = delete;

  Status connect();  // connect now (write_line also connects when needed)
  void close();
  bool connected() const { return fd_ >= 0; }

  Status write_line(const std::string& line) override;
  Result<std::string> read_line(double timeout_seconds) override;
  Status clear() override;
  std::string describe() const override;

 private:
  DeviceError lost(const char* what, int error_number);
  TcpTransportOptions options_;
  int fd_ = -1;
  std::string buffer_;
};

}  // namespace gonio::drivers
