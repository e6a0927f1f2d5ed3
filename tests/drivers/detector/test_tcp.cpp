// The detector driver over raw TCP on loopback against the simulated detector's TCP server.
#include "gonio/drivers/tcp_transport.hpp"
#include "wire_suite.hpp"

namespace detector_test {

struct TcpWire {
  std::unique_ptr<gonio::sim::DetectorTcpServer> server;
  int port = 0;
  void start(SimDetector& sim) {
    server = std::make_unique<gonio::sim::DetectorTcpServer>(sim);
    port = server->start("127.0.0.1", 0);
  }
  std::unique_ptr<gonio::drivers::LineTransport> transport() const {
    gonio::drivers::TcpTransportOptions options;
    options.host = "127.0.0.1";
    options.port = port;
    options.connect_timeout = 1.0;
    return std::make_unique<gonio::drivers::TcpTransport>(options);
  }
  void stop() {
    if (server) server->stop();
  }
};

INSTANTIATE_TYPED_TEST_SUITE_P(Tcp, DetectorWire, TcpWire);

TEST(TcpEndpoint, ParsesHostAndPortAndRefusesNonsense) {
  auto ok = gonio::drivers::parse_tcp_endpoint("127.0.0.1:15025");
  ASSERT_TRUE(ok.ok());
  EXPECT_EQ(ok->host, "127.0.0.1");
  EXPECT_EQ(ok->port, 15025);
  for (const char* bad : {"", "127.0.0.1", ":5025", "host:", "host:99999", "host:50x"}) {
    auto refused = gonio::drivers::parse_tcp_endpoint(bad);
    ASSERT_FALSE(refused.ok()) << bad;
    EXPECT_EQ(refused.error().kind, ErrorKind::invalid_argument);
  }
}

TEST(TcpTransport, NobodyListeningIsDisconnectedAndRetryable) {
  // Bind a port and close it again: nothing listens there now.
  SimDetectorConfig config = rig_config();
  gonio::sim::VirtualClock clock;
  FaultScript faults;
  SimDetector sim(config, clock, faults, nullptr, nullptr, 1);
  int port = 0;
  {
    gonio::sim::DetectorTcpServer server(sim);
    port = server.start("127.0.0.1", 0);
  }
  gonio::drivers::TcpTransport transport({"127.0.0.1", port, 1.0, "\n"});
  auto status = transport.write_line("*IDN?");
  ASSERT_FALSE(status.ok());
  EXPECT_EQ(status.error().kind, ErrorKind::disconnected);
  EXPECT_TRUE(status.error().retryable);
  EXPECT_EQ(status.error().native_code, ECONNREFUSED) << status.error().describe();
}

TEST(ScpiDetectorTcp, WrongIdentityIsRefusedNamingBoth) {
  gonio::sim::VirtualClock clock;
  FaultScript faults;
  SimDetectorConfig config = rig_config();
  config.identity = "ACME,OTHER-1,0,0";
  SimDetector sim(config, clock, faults, nullptr, nullptr, 1);
  gonio::sim::DetectorTcpServer server(sim);
  const int port = server.start("127.0.0.1", 0);
  ScpiDetectorOptions options;
  options.identity_prefix = "GONIO,PD-300";
  ScpiDetector detector(std::make_unique<gonio::drivers::TcpTransport>(
                            gonio::drivers::TcpTransportOptions{"127.0.0.1", port, 1.0, "\n"}),
                        options);
  auto info = detector.configure();
  ASSERT_FALSE(info.ok());
  EXPECT_EQ(info.error().kind, ErrorKind::protocol);
  EXPECT_FALSE(info.error().retryable);
  EXPECT_NE(info.error().message.find("ACME,OTHER-1"), std::string::npos);
  EXPECT_NE(info.error().message.find("GONIO,PD-300"), std::string::npos);
}

TEST(ScpiDetectorTcp, OutOfRangeSettingsAreInvalidArguments) {
  gonio::sim::VirtualClock clock;
  FaultScript faults;
  SimDetector sim(rig_config(), clock, faults, nullptr, nullptr, 1);
  gonio::sim::DetectorTcpServer server(sim);
  const int port = server.start("127.0.0.1", 0);
  ScpiDetectorOptions options;
  options.identity_prefix = "GONIO,PD-300";
  ScpiDetector detector(std::make_unique<gonio::drivers::TcpTransport>(
                            gonio::drivers::TcpTransportOptions{"127.0.0.1", port, 1.0, "\n"}),
                        options);
  ASSERT_TRUE(detector.configure().ok());
  auto range = detector.set_range(7);
  ASSERT_FALSE(range.ok());
  EXPECT_EQ(range.error().kind, ErrorKind::invalid_argument);
  auto integration = detector.set_integration(0.0);
  ASSERT_FALSE(integration.ok());
  EXPECT_EQ(integration.error().kind, ErrorKind::invalid_argument);
  // The device's own error queue for a command the driver lets through unchecked.
  ASSERT_TRUE(detector.send("CONF:RANGE 12").ok());
  auto error = detector.query("SYST:ERR?", 1.0);
  ASSERT_TRUE(error.ok());
  EXPECT_EQ(*error, "-222,\"Data out of range\"");
}

}  // namespace detector_test
