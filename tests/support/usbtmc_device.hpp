// A simulated USBTMC detector for tests under umockdev (run the test through umockdev-wrapper).
// It adds a USB device (VID:PID, serial, one USBTMC interface with bulk-OUT 0x02 and bulk-IN
// 0x81) to a umockdev testbed and answers libusb's usbfs ioctls in the test process: bulk URBs
// carry USBTMC messages to and from the SimDetector, control URBs answer the USBTMC class
// requests (clear, abort) and the serial-number string descriptor. A detector.power_cycle makes
// the device leave the bus at once and enumerate again, at the next device address, when the
// meter has booted (the fault's duration), as a real USB instrument does.
#pragma once

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>

#include "gonio/sim/detector.hpp"

namespace gonio::test {

struct UsbtmcDeviceOptions {
  std::uint16_t vendor_id = 0x1209;  // pid.codes test VID:PID
  std::uint16_t product_id = 0x0001;
  std::string serial = "SIM0001";
};

// True when the process runs under umockdev-wrapper (else libusb sees the real, empty bus).
bool in_umockdev();

class UsbtmcSimDevice {
 public:
  // Throws std::runtime_error when not under umockdev or the testbed refuses the device.
  UsbtmcSimDevice(sim::SimDetector& detector, UsbtmcDeviceOptions options = {});
  ~UsbtmcSimDevice();
  UsbtmcSimDevice(const UsbtmcSimDevice&) = delete;
  UsbtmcSimDevice& operator=(const UsbtmcSimDevice&) = delete;

  struct Counters {
    std::atomic<std::int64_t> messages_out{0};     // DEV_DEP_MSG_OUT
    std::atomic<std::int64_t> requests_in{0};      // REQUEST_DEV_DEP_MSG_IN
    std::atomic<std::int64_t> bad_tags{0};         // bTag not previous % 255 + 1, or 0, or bad inverse
    std::atomic<std::int64_t> clears{0};           // INITIATE_CLEAR
    std::atomic<std::int64_t> abort_bulk_in{0};    // INITIATE_ABORT_BULK_IN
    std::atomic<std::int64_t> abort_bulk_out{0};   // INITIATE_ABORT_BULK_OUT
    std::atomic<std::int64_t> discarded_urbs{0};   // URBs libusb cancelled (its timeouts)
    std::atomic<int> last_tag{0};
    std::atomic<std::int64_t> enumerations{1};     // 1 at start, one more after each power cycle
  };
  const Counters& counters() const;
  // The next bulk-OUT URB stalls (EPIPE), as a device refusing a malformed message would.
  void stall_next_bulk_out();
  std::string devnode() const;  // the present one: /dev/bus/usb/001/00N

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gonio::test
