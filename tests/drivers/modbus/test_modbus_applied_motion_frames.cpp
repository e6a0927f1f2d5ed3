// The Applied Motion manual's example frames (920-0176 Rev A, as real-devices.md section 1 quotes
// them, CRC included), byte for byte: sent raw to gonio-sim's twin over an RTU pty line (units 1,
// 10 and 11 on one multi-drop line), and captured from what the applied-motion strategy sends on
// an RTU link whose other end is this test. The frames are written out here, not built by code.
#include <gtest/gtest.h>

#include <fcntl.h>
#include <poll.h>
#include <termios.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <thread>
#include <vector>

#include "controller_profiles.hpp"
#include "gonio/drivers/modbus_axis.hpp"
#include "gonio/drivers/modbus_family.hpp"
#include "gonio/sim/axis_model.hpp"
#include "gonio/sim/modbus_server.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
namespace sim = gonio::sim;
using Bytes = std::vector<std::uint8_t>;

namespace {

// The vendor's frames (real-devices.md section 1).
const Bytes kReadStatus = {0x01, 0x03, 0x00, 0x01, 0x00, 0x01, 0xD5, 0xCA};
const Bytes kReadStatusReply = {0x01, 0x03, 0x02, 0x00, 0x09, 0x78, 0x42};  // enabled + in position
const Bytes kWriteSingle = {0x0B, 0x06, 0x00, 0x1D, 0x0B, 0xB8, 0x1E, 0x24};  // unit 11: VE = 3000
const Bytes kWriteDistance = {0x0A, 0x10, 0x00, 0x1E, 0x00, 0x02, 0x04, 0x00, 0x00, 0x75, 0x30, 0x70, 0x8F};
const Bytes kWriteDistanceReply = {0x0A, 0x10, 0x00, 0x1E, 0x00, 0x02, 0x20, 0xB5};
const Bytes kFeedToPosition = {0x01, 0x06, 0x00, 0x7C, 0x00, 0x67, 0x09, 0xF8};  // FP
const Bytes kFeedToLength = {0x01, 0x06, 0x00, 0x7C, 0x00, 0x66, 0xC8, 0x38};    // FL
const Bytes kStop = {0x01, 0x06, 0x00, 0x7C, 0x00, 0xE1, 0x88, 0x5A};            // SK

// The Modbus RTU CRC (polynomial 0xA001), for the frames the manual does not give; checked
// against the vendor's frames first (CrcAgreesWithTheVendorFrames).
Bytes with_crc(Bytes frame) {
  std::uint16_t crc = 0xFFFF;
  for (std::uint8_t b : frame) {
    crc ^= b;
    for (int i = 0; i < 8; ++i) crc = (crc & 1) ? static_cast<std::uint16_t>((crc >> 1) ^ 0xA001) : static_cast<std::uint16_t>(crc >> 1);
  }
  frame.push_back(static_cast<std::uint8_t>(crc & 0xFF));
  frame.push_back(static_cast<std::uint8_t>(crc >> 8));
  return frame;
}

std::string hex(const Bytes& b) {
  std::string s;
  char buffer[4];
  for (std::uint8_t x : b) {
    std::snprintf(buffer, sizeof buffer, "%02X ", x);
    s += buffer;
  }
  return s;
}

void raw_at(int fd, speed_t speed) {
  termios tio{};
  ASSERT_EQ(::tcgetattr(fd, &tio), 0);
  ::cfmakeraw(&tio);
  ::cfsetispeed(&tio, speed);
  ::cfsetospeed(&tio, speed);
  tio.c_cflag &= ~static_cast<tcflag_t>(CSTOPB | PARENB);
  tio.c_cflag |= CS8 | CLOCAL | CREAD;
  ASSERT_EQ(::tcsetattr(fd, TCSANOW, &tio), 0);
}
void raw_115200(int fd) { raw_at(fd, B115200); }

// Reads exactly `n` bytes (or what came within 2 s of wall time).
Bytes read_bytes(int fd, std::size_t n, std::chrono::milliseconds wait = std::chrono::milliseconds(2000)) {
  Bytes out;
  const auto deadline = std::chrono::steady_clock::now() + wait;
  while (out.size() < n && std::chrono::steady_clock::now() < deadline) {
    pollfd p{fd, POLLIN, 0};
    if (::poll(&p, 1, 100) <= 0) continue;
    std::uint8_t buffer[256];
    const ssize_t got = ::read(fd, buffer, std::min(sizeof buffer, n - out.size()));
    if (got > 0) out.insert(out.end(), buffer, buffer + got);
  }
  return out;
}

Bytes transact(int fd, const Bytes& request, std::size_t reply_length,
               std::chrono::milliseconds wait = std::chrono::milliseconds(2000)) {
  EXPECT_EQ(::write(fd, request.data(), request.size()), static_cast<ssize_t>(request.size()));
  return read_bytes(fd, reply_length, wait);
}

sim::SimAxisConfig drive(int unit) {
  sim::SimAxisConfig c;
  c.name = "drive" + std::to_string(unit);
  c.unit = unit;
  c.profile = gonio::test::applied_motion();
  return c;
}

}  // namespace

TEST(AppliedMotionFrames, CrcAgreesWithTheVendorFrames) {
  for (const Bytes& frame : {kReadStatus, kReadStatusReply, kWriteSingle, kWriteDistance, kWriteDistanceReply,
                             kFeedToPosition, kFeedToLength, kStop}) {
    const Bytes body(frame.begin(), frame.end() - 2);
    EXPECT_EQ(with_crc(body), frame) << hex(frame);
  }
}

TEST(AppliedMotionFrames, TheTwinAnswersTheVendorFramesByteForByte) {
  sim::VirtualClock clock(1.0);
  sim::SimAxis unit1(drive(1), clock), unit10(drive(10), clock), unit11(drive(11), clock);
  sim::ModbusServer server(clock);
  sim::RtuLineSettings line;
  line.baud = 115200;
  const std::string path = server.add_rtu_line({&unit1, &unit10, &unit11}, line);
  const int fd = ::open(path.c_str(), O_RDWR | O_NOCTTY);
  ASSERT_GE(fd, 0) << path;
  raw_115200(fd);

  // ME (0x9F) first: the drive powers up disabled; then the status reads "enabled + in position".
  const Bytes enable = with_crc({0x01, 0x06, 0x00, 0x7C, 0x00, 0x9F});
  EXPECT_EQ(transact(fd, enable, enable.size()), enable);
  EXPECT_EQ(transact(fd, kReadStatus, kReadStatusReply.size()), kReadStatusReply);
  EXPECT_EQ(transact(fd, kWriteSingle, kWriteSingle.size()), kWriteSingle);  // the echo
  std::uint16_t ve = 0;
  ASSERT_EQ(unit11.read_registers(29, 1, &ve), 0);
  EXPECT_EQ(ve, 3000);
  EXPECT_EQ(transact(fd, kWriteDistance, kWriteDistanceReply.size()), kWriteDistanceReply);
  std::uint16_t di[2] = {};
  ASSERT_EQ(unit10.read_registers(30, 2, di), 0);
  EXPECT_EQ(di[0], 0);
  EXPECT_EQ(di[1], 30000);
  EXPECT_EQ(transact(fd, kFeedToLength, kFeedToLength.size()), kFeedToLength);
  EXPECT_EQ(transact(fd, kFeedToPosition, kFeedToPosition.size()), kFeedToPosition);
  EXPECT_EQ(transact(fd, kStop, kStop.size()), kStop);
  ::close(fd);
  EXPECT_EQ(server.stats().bad_frames, 0u);
}

// The strategy's frames, captured at the other end of a pty pair where this test plays the drive.
TEST(AppliedMotionFrames, TheDriverSendsTheVendorFrames) {
  const int master = ::posix_openpt(O_RDWR | O_NOCTTY);
  ASSERT_GE(master, 0);
  ASSERT_EQ(::grantpt(master), 0);
  ASSERT_EQ(::unlockpt(master), 0);
  const std::string slave = ::ptsname(master);
  const int held = ::open(slave.c_str(), O_RDWR | O_NOCTTY);  // keeps the line up between opens
  ASSERT_GE(held, 0);
  raw_115200(held);

  std::vector<Bytes> captured;
  std::atomic<bool> done{false};
  std::thread drive([&] {
    Bytes frame;
    while (!done) {
      pollfd p{master, POLLIN, 0};
      if (::poll(&p, 1, 20) <= 0) continue;
      std::uint8_t buffer[256];
      const ssize_t got = ::read(master, buffer, sizeof buffer);
      if (got <= 0) continue;
      frame.insert(frame.end(), buffer, buffer + got);
      // Function 06: 8 bytes, echoed; function 16: 9 + byte count, answered with its first 6.
      const std::size_t need = frame.size() >= 7 && frame[1] == 0x10 ? 9u + frame[6] : 8u;
      if (frame.size() < need) continue;
      captured.push_back(frame);
      const Bytes reply = frame[1] == 0x10 ? with_crc(Bytes(frame.begin(), frame.begin() + 6)) : frame;
      (void)::write(master, reply.data(), reply.size());
      frame.clear();
    }
  });

  LinkOptions o;
  o.response_timeout = std::chrono::milliseconds(500);
  auto link = ModbusLink::rtu({slave, 115200, 'N', 8, 1}, o);
  ASSERT_TRUE(link.ok()) << link.error().describe();
  AxisScale scale;
  auto family = make_family(gonio::test::applied_motion(), scale);
  const std::string where = "unit 10";
  ASSERT_TRUE(family->start_move({**link, 10, where}, 30000).ok());  // DI = 30000, then FP
  ModbusAxis axis(*link, 1, gonio::test::applied_motion(), scale);
  ASSERT_TRUE(axis.emergency_stop().ok());  // SK, as the link's urgent request
  done = true;
  drive.join();
  ::close(held);
  ::close(master);

  ASSERT_EQ(captured.size(), 3u);
  EXPECT_EQ(captured[0], kWriteDistance) << hex(captured[0]);
  EXPECT_EQ(captured[1], with_crc({0x0A, 0x06, 0x00, 0x7C, 0x00, 0x67})) << hex(captured[1]);  // FP to unit 10
  EXPECT_EQ(captured[2], kStop) << hex(captured[2]);
}

// The line time at the line's baud: at 9600 baud 8N1 the read-status exchange (8 + 7 bytes and two
// 3.5-character gaps) takes at least 22 characters x 10 bits / 9600 = 23 ms, in rig time (the
// clock runs at 1 here). A master at another baud is not heard at all, as on a real line.
TEST(AppliedMotionFrames, TheTwinTakesTheLineTimeAtItsBaudAndIgnoresAnotherBaud) {
  sim::VirtualClock clock(1.0);
  sim::SimAxis unit1(drive(1), clock);
  sim::ModbusServer server(clock);
  sim::RtuLineSettings line;
  line.baud = 9600;
  const std::string path = server.add_rtu_line({&unit1}, line);
  const int fd = ::open(path.c_str(), O_RDWR | O_NOCTTY);
  ASSERT_GE(fd, 0) << path;
  raw_at(fd, B9600);
  const auto start = std::chrono::steady_clock::now();
  const Bytes reply = transact(fd, kReadStatus, kReadStatusReply.size());
  const auto took = std::chrono::steady_clock::now() - start;
  EXPECT_EQ(reply.size(), kReadStatusReply.size()) << hex(reply);
  EXPECT_GE(took, std::chrono::milliseconds(22));
  raw_at(fd, B19200);
  // Silence: no reply within 300 ms (the reply at 9600 baud would take 23 ms).
  EXPECT_TRUE(transact(fd, kReadStatus, kReadStatusReply.size(), std::chrono::milliseconds(300)).empty());
  EXPECT_EQ(server.stats().unheard, 1u);
  ::close(fd);
}
