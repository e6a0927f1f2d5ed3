// The detector driver over USBTMC (libusb) against the simulated detector presented as a USB
// device by umockdev; runs under umockdev-wrapper (CMake CROSSCOMPILING_EMULATOR).
#include "gonio/drivers/usbtmc_transport.hpp"
#include "usbtmc_device.hpp"
#include "wire_suite.hpp"

namespace detector_test {

gonio::drivers::UsbtmcTransportOptions usbtmc_options() {
  gonio::drivers::UsbtmcTransportOptions options;
  options.vendor_id = 0x1209;
  options.product_id = 0x0001;
  options.serial = "SIM0001";
  options.io_timeout = 1.0;
  return options;
}

struct UsbtmcWire {
  std::unique_ptr<gonio::test::UsbtmcSimDevice> device;
  void start(SimDetector& sim) { device = std::make_unique<gonio::test::UsbtmcSimDevice>(sim); }
  std::unique_ptr<gonio::drivers::LineTransport> transport() const {
    return std::make_unique<gonio::drivers::UsbtmcTransport>(usbtmc_options());
  }
  void stop() { device.reset(); }
};

INSTANTIATE_TYPED_TEST_SUITE_P(Usbtmc, DetectorWire, UsbtmcWire);

TEST(UsbtmcEndpoint, ParsesVidPidAndSerial) {
  auto full = gonio::drivers::parse_usbtmc_endpoint("1209:0001:SIM0001");
  ASSERT_TRUE(full.ok());
  EXPECT_EQ(full->vendor_id, 0x1209);
  EXPECT_EQ(full->product_id, 0x0001);
  EXPECT_EQ(full->serial, "SIM0001");
  auto any = gonio::drivers::parse_usbtmc_endpoint("0957:1755");
  ASSERT_TRUE(any.ok());
  EXPECT_EQ(any->vendor_id, 0x0957);
  EXPECT_TRUE(any->serial.empty());
  for (const char* bad : {"", "1209", "1209:", "xyz:0001", "12345:0001", "1209:0001:"})
    EXPECT_FALSE(gonio::drivers::parse_usbtmc_endpoint(bad).ok()) << bad;
}

class UsbtmcDevice : public ::testing::Test {
 protected:
  void SetUp() override {
    sim_ = std::make_unique<SimDetector>(rig_config(), clock_, faults_, [] { return 1e-7; },
                                         nullptr, 3);
    device_ = std::make_unique<gonio::test::UsbtmcSimDevice>(*sim_);
  }
  gonio::sim::VirtualClock clock_{1.0};
  FaultScript faults_;
  std::unique_ptr<SimDetector> sim_;
  std::unique_ptr<gonio::test::UsbtmcSimDevice> device_;
};

TEST_F(UsbtmcDevice, TagsRunOneTo255AndWrapWithoutZero) {
  gonio::drivers::UsbtmcTransport transport(usbtmc_options());
  // Each query is two messages (DEV_DEP_MSG_OUT, REQUEST_DEV_DEP_MSG_IN): 140 queries wrap.
  for (int i = 0; i < 140; ++i) {
    ASSERT_TRUE(transport.write_line("*IDN?").ok());
    auto reply = transport.read_line(1.0);
    ASSERT_TRUE(reply.ok()) << reply.error().describe();
    ASSERT_EQ(*reply, "GONIO,PD-300,SIM0001,0.1");
  }
  const auto& counters = device_->counters();
  EXPECT_EQ(counters.messages_out.load(), 140);
  EXPECT_EQ(counters.requests_in.load(), 140);
  EXPECT_EQ(counters.bad_tags.load(), 0);  // the device checked every tag against the previous
  EXPECT_EQ(transport.last_tag(), 280 % 255);
  EXPECT_EQ(counters.last_tag.load(), 280 % 255);
}

TEST_F(UsbtmcDevice, ClearSendsInitiateClear) {
  gonio::drivers::UsbtmcTransport transport(usbtmc_options());
  ASSERT_TRUE(transport.open().ok());
  ASSERT_TRUE(transport.clear().ok());
  EXPECT_EQ(device_->counters().clears.load(), 1);
}

TEST_F(UsbtmcDevice, NoReplyTimesOutAbortsBulkInAndTheNextQueryWorks) {
  gonio::drivers::UsbtmcTransport transport(usbtmc_options());
  ASSERT_TRUE(transport.write_line("*CLS").ok());  // a command without a reply
  auto nothing = transport.read_line(0.1);
  ASSERT_FALSE(nothing.ok());
  EXPECT_EQ(nothing.error().kind, ErrorKind::timeout) << nothing.error().describe();
  EXPECT_EQ(nothing.error().native_code, -7 /* LIBUSB_ERROR_TIMEOUT */);
  EXPECT_EQ(device_->counters().abort_bulk_in.load(), 1);
  EXPECT_GE(device_->counters().discarded_urbs.load(), 1);  // libusb cancelled the bulk-IN URB
  ASSERT_TRUE(transport.write_line("RANGE?").ok());
  auto reply = transport.read_line(1.0);
  ASSERT_TRUE(reply.ok()) << reply.error().describe();
  EXPECT_EQ(*reply, "6");
}

TEST_F(UsbtmcDevice, StalledBulkOutIsAbortedAndTheNextQueryWorks) {
  gonio::drivers::UsbtmcTransport transport(usbtmc_options());
  ASSERT_TRUE(transport.open().ok());
  device_->stall_next_bulk_out();
  auto stalled = transport.write_line("*IDN?");
  ASSERT_FALSE(stalled.ok());
  EXPECT_EQ(stalled.error().kind, ErrorKind::protocol) << stalled.error().describe();
  EXPECT_EQ(stalled.error().native_code, -9 /* LIBUSB_ERROR_PIPE */);
  EXPECT_EQ(device_->counters().abort_bulk_out.load(), 1);
  ASSERT_TRUE(transport.write_line("*IDN?").ok());
  auto reply = transport.read_line(1.0);
  ASSERT_TRUE(reply.ok()) << reply.error().describe();
  EXPECT_EQ(*reply, "GONIO,PD-300,SIM0001,0.1");
}

TEST_F(UsbtmcDevice, WrongSerialIsNotFound) {
  auto options = usbtmc_options();
  options.serial = "OTHER";
  gonio::drivers::UsbtmcTransport transport(options);
  auto status = transport.open();
  ASSERT_FALSE(status.ok());
  EXPECT_EQ(status.error().kind, ErrorKind::disconnected);
  EXPECT_NE(status.error().message.find("1209:0001:OTHER"), std::string::npos);
}

}  // namespace detector_test
