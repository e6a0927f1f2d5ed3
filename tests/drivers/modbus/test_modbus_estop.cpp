// The emergency stop at the driver level (issue 12), over TCP and over RTU on a pty: the stop's
// write pre-empts a poll stuck on a dropped reply, a backoff, a reconnect loop and a connect that
// hangs, and reaches the server well before the other request's timeout would have let it; no
// write but the stop reaches the unit after it; a refused or unreachable stop is an error naming
// the axis, at once; a late reply to an abandoned request is never taken for the stop's.
// Time bounds are generous (kBound against seconds of timeout or backoff): they prove what the
// stop did not wait for, they measure nothing (bench/bench_estop.cpp does).
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <numbers>
#include <optional>
#include <stdexcept>
#include <string>
#include <thread>
#include <vector>

#include "gonio/drivers/modbus_axis.hpp"
#include "axis_settings.hpp"
#include "test_server.hpp"
#include "controller_profiles.hpp"

using namespace gonio::drivers;
using namespace gonio::drivers::modbus;
using namespace std::chrono_literals;
using gonio::test::Arrival;
using gonio::test::ScriptedFault;
using gonio::test::ServerFault;
using gonio::test::TestModbusServer;

namespace {

using Clock = std::chrono::steady_clock;
constexpr double kDeg = std::numbers::pi / 180.0;
// What a stop may take in these tests: far below the 2 s response timeouts and 1-2 s backoffs it
// must not wait for, far above the fraction of a millisecond it takes.
constexpr auto kBound = 500ms;

AxisSettings settings() { return gonio::test::example_axis_settings(); }

LinkOptions options(std::chrono::milliseconds response_timeout, std::chrono::milliseconds backoff) {
  LinkOptions o;
  o.response_timeout = response_timeout;
  o.max_retries = 3;
  o.backoff_initial = backoff;
  o.backoff_max = backoff;
  return o;
}

// A link's log lines, to wait on: a retry's line is written right before its backoff begins.
class LogLines {
 public:
  LogSink sink() {
    return [this](LogLevel, const std::string& line) {
      std::lock_guard lock(mutex_);
      lines_.push_back(line);
      changed_.notify_all();
    };
  }
  bool wait_for(const std::string& fragment, std::chrono::milliseconds timeout = 10s) {
    std::unique_lock lock(mutex_);
    return changed_.wait_for(lock, timeout, [&] { return count_locked(fragment) > 0; });
  }
  int count(const std::string& fragment) {
    std::lock_guard lock(mutex_);
    return count_locked(fragment);
  }

 private:
  int count_locked(const std::string& fragment) const {
    int n = 0;
    for (const auto& l : lines_) n += l.find(fragment) != std::string::npos ? 1 : 0;
    return n;
  }
  std::mutex mutex_;
  std::condition_variable changed_;
  std::vector<std::string> lines_;
};

// A server (TCP or RTU) and one link to it; `lines` outlives the link that logs into it.
struct Rig {
  Rig(bool rtu, LinkOptions o, std::vector<int> units = {1}) {
    server = rtu ? TestModbusServer::rtu(units.front()) : TestModbusServer::tcp(units);
    o.log = lines.sink();
    auto made = rtu ? ModbusLink::rtu({server->device(), 115200, 'N', 8, 1}, o)
                    : ModbusLink::tcp({"127.0.0.1", server->port()}, o);
    if (!made) throw std::runtime_error(made.error().describe());
    link = *made;
  }
  LogLines lines;
  std::unique_ptr<TestModbusServer> server;
  std::shared_ptr<ModbusLink> link;
};

bool is_stop(const Arrival& a, int unit = 1) {
  return a.unit == unit && a.function == 6 && a.address == 0 && a.value == 5;
}

std::optional<std::size_t> stop_index(const std::vector<Arrival>& arrivals, int unit = 1) {
  for (std::size_t i = 0; i < arrivals.size(); ++i)
    if (is_stop(arrivals[i], unit)) return i;
  return std::nullopt;
}

// Waits until `n` requests of `function` (to unit 1) have arrived in all.
bool wait_for_function(TestModbusServer& server, int function, std::size_t n = 1) {
  return server.wait_for([&](const std::vector<Arrival>& arrivals) {
    std::size_t seen = 0;
    for (const Arrival& a : arrivals) seen += a.function == function ? 1 : 0;
    return seen >= n;
  });
}

std::string name(const ::testing::TestParamInfo<bool>& info) {
  return info.param ? "rtu" : "tcp";
}

class ModbusEstop : public ::testing::TestWithParam<bool> {};

}  // namespace

// A poll waits for a reply the server never sends (2 s response timeout, retries after it): the
// stop goes out at once, the poll's wait is abandoned and its request sent again after the stop.
// On RTU the stop follows the frame in flight: the server sees whole frames only, in order.
TEST_P(ModbusEstop, StopDoesNotWaitForAPollWhoseReplyIsDropped) {
  Rig rig(GetParam(), options(2000ms, 1000ms));
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  rig.link->reset_stats();
  rig.server->push_faults({{ServerFault::timeout, 0, 3}});  // the next read is never answered
  std::optional<Result<AxisState>> polled;
  std::thread poller([&] { polled = axis.poll(); });
  const bool in_flight = wait_for_function(*rig.server, 3, 3);  // IDENT, FIRMWARE, the poll's read

  const auto t0 = Clock::now();
  const Status st = axis.emergency_stop();
  const auto returned = Clock::now();
  poller.join();

  ASSERT_TRUE(in_flight);
  ASSERT_TRUE(st.ok()) << st.error().describe();
  EXPECT_LT(returned - t0, kBound);
  const auto arrivals = rig.server->arrivals();
  const auto stop = stop_index(arrivals);
  ASSERT_TRUE(stop);
  EXPECT_LT(arrivals[*stop].at - t0, kBound) << "the stop waited for the poll's reply";
  ASSERT_TRUE(polled && polled->ok()) << (polled ? polled->error().describe() : "no poll");
  // The server saw the poll's read, the stop right after it, and the read again.
  ASSERT_EQ(arrivals.size(), *stop + 2);
  EXPECT_EQ(arrivals[*stop - 1].function, 3);
  EXPECT_EQ(arrivals[*stop + 1].function, 3);
  EXPECT_EQ(rig.server->bad_frames(), 0u);
  const auto stats = rig.link->stats();
  EXPECT_EQ(stats.urgent, 1u);
  EXPECT_EQ(stats.preempted, 1u);
  EXPECT_EQ(stats.retries, 0u);  // a pre-emption is not the device's fault
  EXPECT_EQ(stats.errors_of(ErrorKind::timeout), 0u);
  EXPECT_EQ(rig.lines.count("gave way to an urgent request"), 1);
}

// The poll's first attempt timed out and it waits out a 2 s backoff: the stop does not wait for
// it, and the poll's retry goes out after the stop, at once (the backoff ends early).
TEST_P(ModbusEstop, StopDoesNotWaitForABackoff) {
  Rig rig(GetParam(), options(50ms, 2000ms));
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  rig.server->push_faults({{ServerFault::timeout, 0, 3}});
  std::optional<Result<AxisState>> polled;
  Clock::time_point poll_done;
  std::thread poller([&] {
    polled = axis.poll();
    poll_done = Clock::now();
  });
  const bool backing_off = rig.lines.wait_for("retry 1 of 3");  // written right before the backoff

  const auto t0 = Clock::now();
  const Status st = axis.emergency_stop();
  poller.join();

  ASSERT_TRUE(backing_off);
  ASSERT_TRUE(st.ok()) << st.error().describe();
  const auto arrivals = rig.server->arrivals();
  const auto stop = stop_index(arrivals);
  ASSERT_TRUE(stop);
  EXPECT_LT(arrivals[*stop].at - t0, kBound) << "the stop waited for the poll's backoff";
  ASSERT_TRUE(polled && polled->ok()) << (polled ? polled->error().describe() : "no poll");
  EXPECT_LT(poll_done - t0, kBound) << "the poll's backoff did not end with the stop";
  ASSERT_EQ(arrivals.size(), *stop + 2);  // the retry came after the stop
  EXPECT_EQ(arrivals[*stop + 1].function, 3);
  EXPECT_EQ(rig.server->bad_frames(), 0u);
  EXPECT_EQ(rig.link->stats().retries, 1u);
}

// The connection went away and the poll is in its reconnect loop (connects refused, 1 s
// backoffs). The controller comes back: the stop connects at once, without waiting for the loop.
TEST(ModbusEstopTcp, StopDoesNotWaitForAReconnectLoop) {
  auto o = options(2000ms, 1000ms);
  o.max_reconnects = 5;
  Rig rig(false, o);
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  rig.server->pause_listening();
  std::optional<Result<AxisState>> polled;
  std::thread poller([&] { polled = axis.poll(); });
  const bool looping = rig.lines.wait_for("trying again");  // a connect refused; its backoff begins
  rig.server->resume_listening();

  const auto t0 = Clock::now();
  const Status st = axis.emergency_stop();
  const auto returned = Clock::now();
  poller.join();

  ASSERT_TRUE(looping);
  ASSERT_TRUE(st.ok()) << st.error().describe();
  EXPECT_LT(returned - t0, kBound) << "the stop waited for the reconnect loop";
  const auto arrivals = rig.server->arrivals();
  const auto stop = stop_index(arrivals);
  ASSERT_TRUE(stop);
  EXPECT_LT(arrivals[*stop].at - t0, kBound);
  ASSERT_TRUE(polled && polled->ok()) << (polled ? polled->error().describe() : "no poll");
  EXPECT_EQ(arrivals.back().function, 3);  // the poll's read went out after the stop
}

// A controller that never answers a connect (its listen queue is full, so SYNs are dropped): the
// poll's connect would hold the wire for its whole timeout. The stop abandons that connect, tries
// one of its own (100 ms) and reports the axis unconfirmed at once.
TEST(ModbusEstopTcp, StopDoesNotWaitForAConnectThatHangs) {
  const int listener = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_GE(listener, 0);
  sockaddr_in addr{};
  addr.sin_family = AF_INET;
  addr.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  ASSERT_EQ(::bind(listener, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);
  ASSERT_EQ(::listen(listener, 0), 0);  // one pending connection fills the queue
  socklen_t length = sizeof addr;
  ::getsockname(listener, reinterpret_cast<sockaddr*>(&addr), &length);
  const int filler = ::socket(AF_INET, SOCK_STREAM, 0);
  ASSERT_EQ(::connect(filler, reinterpret_cast<sockaddr*>(&addr), sizeof addr), 0);

  auto o = options(1000ms, 1000ms);
  o.max_reconnects = 0;
  o.urgent_connect_timeout = 100ms;
  auto link = *ModbusLink::tcp({"127.0.0.1", ntohs(addr.sin_port)}, o);
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  std::optional<Result<AxisState>> polled;
  std::thread poller([&] { polled = axis.poll(); });
  while (link->stats().connects == 0) std::this_thread::yield();  // the poll's connect is under way

  const auto t0 = Clock::now();
  const Status st = axis.emergency_stop();
  const auto returned = Clock::now();
  poller.join();
  ::close(filler);
  ::close(listener);

  ASSERT_FALSE(st.ok());
  EXPECT_LT(returned - t0, kBound) << "the stop waited for the poll's connect";
  EXPECT_NE(st.error().message.find("emergency stop on unit 1 (tcp 127.0.0.1:"), std::string::npos)
      << st.error().message;
  EXPECT_NE(st.error().message.find("NOT confirmed"), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find("by hand"), std::string::npos) << st.error().message;
  EXPECT_EQ(link->stats().preempted, 1u);
  EXPECT_FALSE(polled && polled->ok());
}

// A take-up leg is pending when the stop comes; a poll would chain the final leg, and another
// thread keeps commanding moves through the link itself (as a move_to that passed the axis's own
// check just before the stop would): after the stop, the server sees reads only.
TEST_P(ModbusEstop, NoWriteReachesTheUnitAfterTheStop) {
  Rig rig(GetParam(), options(250ms, 1ms));
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  ASSERT_TRUE(axis.move_to(5.0 * kDeg).ok());
  for (int i = 0; i < 20 && axis.poll()->moving; ++i) {
  }
  ASSERT_TRUE(axis.move_to(1.0 * kDeg).ok());  // from above: the take-up leg is commanded
  ASSERT_TRUE(axis.move_in_progress());

  std::atomic<bool> stopped{false};
  std::atomic<int> writes_after{0}, refused_after{0};
  std::thread writer([&] {
    const std::array<std::uint16_t, 2> target = encode_i32(90000, WordOrder::high_first);
    for (int done = 0; done < 200;) {
      const bool after = stopped.load();
      auto a = rig.link->write_registers(1, 2, target);
      auto b = rig.link->write_register(1, 0, 1);
      if (after) {
        ++done;
        writes_after += (a.ok() ? 1 : 0) + (b.ok() ? 1 : 0);
        refused_after += (a.ok() ? 0 : 1) + (b.ok() ? 0 : 1);
      }
    }
  });
  std::thread mover([&] {
    for (int done = 0; done < 100;) {
      const bool after = stopped.load();
      for (int i = 0; i < 5; ++i) {
        auto r = axis.poll();
        if (!r.ok() || !r->moving) break;
      }
      auto m = axis.move_to(-3.0 * kDeg);
      if (after) {
        ++done;
        EXPECT_FALSE(m.ok());
      }
    }
  });
  const bool moving = wait_for_function(*rig.server, 6, 10);  // moves are going out
  const Status st = axis.emergency_stop();
  stopped = true;
  writer.join();
  mover.join();

  ASSERT_TRUE(moving);
  ASSERT_TRUE(st.ok()) << st.error().describe();
  EXPECT_EQ(writes_after.load(), 0);
  EXPECT_EQ(refused_after.load(), 400);
  const auto arrivals = rig.server->arrivals();
  const auto stop = stop_index(arrivals);
  ASSERT_TRUE(stop);
  int reads = 0;
  for (std::size_t i = *stop + 1; i < arrivals.size(); ++i) {
    EXPECT_EQ(arrivals[i].function, 3)
        << "a write (function " << arrivals[i].function << " at " << arrivals[i].address
        << ") reached the unit after the stop";
    ++reads;
  }
  EXPECT_GT(reads, 0);  // polls went on and were answered
  auto state = axis.poll();
  ASSERT_TRUE(state.ok()) << state.error().describe();
  EXPECT_FALSE(state->moving);
  EXPECT_FALSE(axis.move_in_progress());
  auto refused = axis.move_to(2.0 * kDeg);
  ASSERT_FALSE(refused.ok());
  EXPECT_NE(refused.error().message.find("emergency stop holds this axis"), std::string::npos)
      << refused.error().message;
  EXPECT_EQ(rig.server->bad_frames(), 0u);

  // Released, the axis moves again; the pending take-up leg was voided, not resumed.
  axis.release_emergency_stop();
  const auto moves = rig.server->move_log().size();
  ASSERT_TRUE(axis.poll().ok());
  EXPECT_EQ(rig.server->move_log().size(), moves);
  ASSERT_TRUE(axis.move_to(2.0 * kDeg).ok());
  for (int i = 0; i < 20 && axis.poll()->moving; ++i) {
  }
  EXPECT_EQ(rig.server->reg32(1, 4), 2000);
}

// A take-up leg is pending when the stop comes and nothing polls until the stop is released: the
// final leg is never commanded (the sequence died with the stop), the axis reports itself at rest.
TEST_P(ModbusEstop, APendingTakeUpLegIsVoidedNotResumed) {
  Rig rig(GetParam(), options(250ms, 1ms));
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  ASSERT_TRUE(axis.move_to(5.0 * kDeg).ok());
  for (int i = 0; i < 20 && axis.poll()->moving; ++i) {
  }
  ASSERT_TRUE(axis.move_to(1.0 * kDeg).ok());  // the take-up leg goes to 0.98 deg
  const auto moves = rig.server->move_log().size();
  ASSERT_TRUE(axis.emergency_stop().ok());
  axis.release_emergency_stop();
  for (int i = 0; i < 5; ++i) {
    auto state = axis.poll();
    ASSERT_TRUE(state.ok()) << state.error().describe();
    EXPECT_FALSE(state->moving);
  }
  EXPECT_EQ(rig.server->move_log().size(), moves) << "the final leg was commanded after the stop";
}

// The hold is per unit: another axis on the same link keeps moving.
TEST(ModbusEstopTcp, TheHoldIsPerUnit) {
  Rig rig(false, options(250ms, 1ms), {1, 2});
  ModbusAxis a1(rig.link, 1, gonio::test::gonio_default()), a2(rig.link, 2, gonio::test::gonio_default());
  ASSERT_TRUE(a1.configure(settings()).ok());
  ASSERT_TRUE(a2.configure(settings()).ok());
  ASSERT_TRUE(a1.emergency_stop().ok());
  ASSERT_TRUE(a2.move_to(4.0 * kDeg).ok());
  EXPECT_EQ(rig.server->reg32(2, 2), 4000);
  const auto before = rig.server->requests();
  auto refused = rig.link->write_register(1, 0, 1);
  ASSERT_FALSE(refused.ok());
  EXPECT_EQ(refused.error().kind, ErrorKind::device_fault);
  EXPECT_NE(refused.error().message.find("an emergency stop holds unit 1"), std::string::npos)
      << refused.error().message;
  EXPECT_EQ(rig.server->requests(), before);  // refused without traffic
  EXPECT_TRUE(rig.link->read_registers(1, 1, 5).ok());
}

// The controller refuses the stop (exception 04): the error names the axis and says to stop it
// by hand, at once (no retry, no backoff); the axis stays held.
TEST_P(ModbusEstop, RefusedStopNamesTheAxisAtOnce) {
  Rig rig(GetParam(), options(2000ms, 1000ms));
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  rig.server->push_faults({{ServerFault::exception, 4, 6}});
  const auto t0 = Clock::now();
  const Status st = axis.emergency_stop();
  EXPECT_LT(Clock::now() - t0, kBound);
  ASSERT_FALSE(st.ok());
  EXPECT_EQ(st.error().kind, ErrorKind::exception);
  EXPECT_EQ(st.error().native_code, 4);
  const std::string where = "emergency stop on unit 1 (" + rig.link->name() + ") NOT confirmed";
  EXPECT_NE(st.error().message.find(where), std::string::npos) << st.error().message;
  EXPECT_NE(st.error().message.find("stop this axis by hand"), std::string::npos);
  EXPECT_EQ(rig.link->stats().retries, 0u);
  const auto arrivals = rig.server->arrivals();
  EXPECT_EQ(
      std::count_if(arrivals.begin(), arrivals.end(), [](const Arrival& a) { return is_stop(a); }),
      1);
  EXPECT_FALSE(axis.move_to(2.0 * kDeg).ok());
  EXPECT_TRUE(rig.server->move_log().empty());
}

// The stop's first frame is lost (no reply): it goes again after the urgent timeout (25 ms, or on
// RTU twice the frames' line time), not after the 2 s a poll would wait, and is confirmed.
TEST_P(ModbusEstop, ALostStopFrameIsSentAgainAfterTheUrgentTimeout) {
  LinkOptions o = options(2000ms, 1000ms);
  o.urgent_response_timeout = 25ms;
  Rig rig(GetParam(), o);
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  rig.server->push_faults({{ServerFault::timeout, 0, 6}});
  const auto t0 = Clock::now();
  const Status st = axis.emergency_stop();
  ASSERT_TRUE(st.ok()) << st.error().describe();
  EXPECT_LT(Clock::now() - t0, kBound);
  std::vector<Clock::time_point> stops;
  for (const Arrival& a : rig.server->arrivals())
    if (is_stop(a)) stops.push_back(a.at);
  ASSERT_EQ(stops.size(), 2u);
  EXPECT_GE(stops[1] - stops[0], 20ms);  // it waited for the first one's reply, briefly
  EXPECT_LT(stops[1] - stops[0], 200ms);
  EXPECT_EQ(rig.link->stats().urgent, 1u);
}

// The controller is gone: the stop tries one connect and reports the axis unconfirmed at once
// (the link's 2 s timeouts, 1 s backoffs and 3 reconnects are not its business).
TEST_P(ModbusEstop, UnreachableControllerIsReportedAtOnce) {
  auto o = options(2000ms, 1000ms);
  o.max_reconnects = 3;
  std::unique_ptr<Rig> rig;
  std::shared_ptr<ModbusLink> link;
  if (GetParam()) {
    auto made = ModbusLink::rtu({"/dev/gonio-no-such-tty", 115200, 'N', 8, 1}, o);
    ASSERT_TRUE(made.ok());
    link = *made;
  } else {
    rig = std::make_unique<Rig>(false, o);
    link = rig->link;
    ASSERT_TRUE(link->read_registers(1, 1, 5).ok());  // connected
    rig->server.reset();                              // and now the controller is gone
  }
  ModbusAxis axis(link, 1, gonio::test::gonio_default());
  const auto t0 = Clock::now();
  const Status st = axis.emergency_stop();
  EXPECT_LT(Clock::now() - t0, kBound);
  ASSERT_FALSE(st.ok());
  EXPECT_NE(
      st.error().message.find("emergency stop on unit 1 (" + link->name() + ") NOT confirmed"),
      std::string::npos)
      << st.error().message;
  EXPECT_NE(st.error().message.find("one immediate connect"), std::string::npos)
      << st.error().message;
}

// A write's reply is withheld; the stop pre-empts it; the server then sends that late reply (the
// echo of CONTROL = 1) before refusing the stop. The late echo must not pass for the stop's
// confirmation: the stop is reported refused. The pre-empted write then meets the hold.
TEST_P(ModbusEstop, LateReplyIsNeverTakenForTheStopsReply) {
  Rig rig(GetParam(), options(2000ms, 1000ms));
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  rig.server->push_faults({{ServerFault::late, 0, 6}, {ServerFault::exception, 4, 6}});
  std::optional<Status> written;
  std::thread writer([&] { written = rig.link->write_register(1, 0, 1); });
  const bool in_flight = rig.server->wait_for([](const std::vector<Arrival>& arrivals) {
    return !arrivals.empty() && arrivals.back().function == 6 && arrivals.back().value == 1;
  });
  const Status st = axis.emergency_stop();
  writer.join();

  ASSERT_TRUE(in_flight);
  ASSERT_FALSE(st.ok()) << "the late echo of CONTROL = 1 was taken for the stop's reply";
  EXPECT_EQ(st.error().kind, ErrorKind::exception);
  EXPECT_EQ(st.error().native_code, 4);
  ASSERT_TRUE(written);
  ASSERT_FALSE(written->ok());
  EXPECT_NE(written->error().message.find("an emergency stop holds unit 1"), std::string::npos)
      << written->error().message;
  EXPECT_EQ(rig.link->stats().errors_of(ErrorKind::protocol), 0u);
}

// A read's reply comes late, after the stop went out: it is discarded (not a protocol error),
// the stop is confirmed by its own reply and the read, sent again, gets its own.
TEST_P(ModbusEstop, LateReadReplyIsDiscarded) {
  Rig rig(GetParam(), options(2000ms, 1000ms));
  ModbusAxis axis(rig.link, 1, gonio::test::gonio_default());
  ASSERT_TRUE(axis.configure(settings()).ok());
  rig.server->set_reg(1, 5, 1234);
  rig.server->push_faults({{ServerFault::late, 0, 3}});
  std::optional<Result<std::vector<std::uint16_t>>> read;
  std::thread reader([&] { read = rig.link->read_registers(1, 4, 2); });
  const bool in_flight = wait_for_function(*rig.server, 3, 3);
  const Status st = axis.emergency_stop();
  reader.join();

  ASSERT_TRUE(in_flight);
  ASSERT_TRUE(st.ok()) << st.error().describe();
  ASSERT_TRUE(read && read->ok()) << (read ? read->error().describe() : "no read");
  EXPECT_EQ((**read)[1], 1234);
  const auto stats = rig.link->stats();
  EXPECT_EQ(stats.errors_of(ErrorKind::protocol), 0u);
  EXPECT_EQ(stats.errors_of(ErrorKind::timeout), 0u);
  EXPECT_EQ(stats.failures, 0u);
}

INSTANTIATE_TEST_SUITE_P(TcpAndRtu, ModbusEstop, ::testing::Values(false, true), name);
