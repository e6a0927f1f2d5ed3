// The detector driver over a pty through libserialport (with the test-only pty shim preloaded)
// against the simulated detector's pty server.
#include <unistd.h>

#include <filesystem>

#include "gonio/drivers/serial_transport.hpp"
#include "wire_suite.hpp"

namespace detector_test {

// A stable name for the detector's pty, re-pointed after a disconnect (like a udev by-id link).
inline std::string link_path() {
  static int counter = 0;
  return (std::filesystem::temp_directory_path() /
          ("gonio-detector-" + std::to_string(::getpid()) + "-" + std::to_string(++counter)))
      .string();
}

struct PtyWire {
  std::unique_ptr<gonio::sim::DetectorPtyServer> server;
  std::string link;
  void start(SimDetector& sim) {
    server = std::make_unique<gonio::sim::DetectorPtyServer>(sim);
    link = link_path();
    server->start(link);
  }
  std::unique_ptr<gonio::drivers::LineTransport> transport() const {
    gonio::drivers::SerialTransportOptions options;
    options.path = link;
    options.baud = 115200;
    return std::make_unique<gonio::drivers::SerialTransport>(options);
  }
  void stop() {
    if (server) server->stop();
  }
};

INSTANTIATE_TYPED_TEST_SUITE_P(Pty, DetectorWire, PtyWire);

TEST(SerialEndpoint, ParsesPathAndBaud) {
  auto plain = gonio::drivers::parse_serial_endpoint("/dev/ttyUSB0");
  ASSERT_TRUE(plain.ok());
  EXPECT_EQ(plain->path, "/dev/ttyUSB0");
  EXPECT_EQ(plain->baud, 115200);
  auto with_baud = gonio::drivers::parse_serial_endpoint("/dev/ttyUSB0,9600");
  ASSERT_TRUE(with_baud.ok());
  EXPECT_EQ(with_baud->baud, 9600);
  for (const char* bad : {"", "ttyUSB0", "/dev/ttyUSB0,", "/dev/ttyUSB0,fast"})
    EXPECT_FALSE(gonio::drivers::parse_serial_endpoint(bad).ok()) << bad;
}

TEST(SerialTransport, MissingDeviceIsDisconnectedNamingThePath) {
  gonio::drivers::SerialTransport transport({"/dev/gonio-no-such-port", 115200, "\n", 1.0});
  auto status = transport.write_line("*IDN?");
  ASSERT_FALSE(status.ok());
  EXPECT_EQ(status.error().kind, ErrorKind::disconnected);
  EXPECT_EQ(status.error().native_code, ENOENT);
  EXPECT_NE(status.error().message.find("/dev/gonio-no-such-port"), std::string::npos);
}

}  // namespace detector_test
