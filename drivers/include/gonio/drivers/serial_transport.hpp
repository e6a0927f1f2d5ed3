// Serial line transport on libserialport, 8N1, no flow control. libserialport reports a dead line
// only on writes and on sp_input_waiting (reads return 0 exactly like a timeout), so reads wait in
// short slices and poll sp_input_waiting between them. Opens lazily and again after a disconnect.
#pragma once

#include <string>

#include "gonio/drivers/detector.hpp"

struct sp_port;

namespace gonio::drivers {

struct SerialTransportOptions {
  std::string path;        // /dev/ttyUSB0, or a symlink to it (resolved on every open)
  int baud = 115200;
  std::string terminator = "\n";  // what ends each line sent; replies end at its last byte
  double write_timeout = 1.0;  // seconds
};

// "path[,baud]" (the rig file's serial endpoint) -> options.
Result<SerialTransportOptions> parse_serial_endpoint(const std::string& endpoint);

class SerialTransport final : public LineTransport {
 public:
  explicit SerialTransport(SerialTransportOptions options);
  ~SerialTransport() override;
  SerialTransport(const SerialTransport&) = delete;
  SerialTransport& operator=(const SerialTransport&) = delete;

  Status open();
  void close();
  bool is_open() const { return port_ != nullptr; }

  Status write_line(const std::string& line) override;
  Result<std::string> read_line(double timeout_seconds) override;
  Status clear() override;
  std::string describe() const override;

 private:
  SerialTransportOptions options_;
  sp_port* port_ = nullptr;
  std::string opened_path_;
  std::string buffer_;
};

}  // namespace gonio::drivers
