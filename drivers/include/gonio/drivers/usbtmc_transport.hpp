// USBTMC line transport on libusb (USB Test & Measurement Class 1.0): each command goes out as one
// DEV_DEP_MSG_OUT bulk message, each reply comes in after a REQUEST_DEV_DEP_MSG_IN; both carry the
// 12-byte header with bTag (1..255, never 0) and its inverse. clear() is INITIATE_CLEAR plus
// CHECK_CLEAR_STATUS; a failed transfer is aborted (INITIATE_ABORT_BULK_OUT/IN) so the device and
// the host agree on what is in flight. Opens lazily and again after the device went away.
#pragma once

#include <cstdint>
#include <string>

#include "gonio/drivers/detector.hpp"

struct libusb_context;
struct libusb_device_handle;

namespace gonio::drivers {

struct UsbtmcTransportOptions {
  std::uint16_t vendor_id = 0;
  std::uint16_t product_id = 0;
  std::string serial;          // empty: the first device with this VID:PID
  double io_timeout = 2.0;     // seconds for a bulk-OUT message and control requests
  std::uint32_t max_transfer = 4096;  // bytes asked for per REQUEST_DEV_DEP_MSG_IN
};

// "VID:PID[:serial]" in hex (the rig file's usbtmc endpoint), e.g. "1209:0001:SIM0001".
Result<UsbtmcTransportOptions> parse_usbtmc_endpoint(const std::string& endpoint);

class UsbtmcTransport final : public LineTransport {
 public:
  explicit UsbtmcTransport(UsbtmcTransportOptions options);
  ~UsbtmcTransport() override;
  UsbtmcTransport(const UsbtmcTransport&) = delete;
  UsbtmcTransport& operator=(const UsbtmcTransport&) = delete;

  Status open();
  void close();
  bool is_open() const { return handle_ != nullptr; }

  Status write_line(const std::string& line) override;  // one message, EOM set
  Result<std::string> read_line(double timeout_seconds) override;
  Status clear() override;
  std::string describe() const override;

  std::uint8_t last_tag() const { return tag_; }

 private:
  std::uint8_t next_tag();
  DeviceError failed(int code, const char* what);
  void abort_bulk_out(std::uint8_t tag);
  void abort_bulk_in(std::uint8_t tag);
  Result<int> control_in(std::uint8_t request, std::uint16_t value, std::uint16_t index,
                         unsigned char* data, std::uint16_t length, bool to_endpoint);

  UsbtmcTransportOptions options_;
  libusb_context* context_ = nullptr;
  libusb_device_handle* handle_ = nullptr;
  int interface_ = -1;
  unsigned char out_endpoint_ = 0;
  unsigned char in_endpoint_ = 0;
  std::uint8_t tag_ = 0;  // the last bTag used; the next is tag_ % 255 + 1
  std::string pending_;   // reply bytes of a message without EOM yet
};

}  // namespace gonio::drivers
