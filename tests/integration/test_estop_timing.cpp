// Safety (issue 7): an emergency stop reaches every axis within one poll cycle, even while a move
// is running. The test slows the rig (time scale 0.2: a rig second lasts 5 wall seconds), waits
// in gonio-sim's command log for the first long move of the paper's sweep, posts /v1/estop during
// it, and checks the simulator's own record: every axis got its estop within one poll cycle of
// the request, the moving axis came to rest short of its target (the rest position the simulator
// logs with the estop), and no axis was commanded afterwards.
//
// The request's rig time comes from gonio-sim's clock (rig = (wall - start) * scale, steady
// clock): the start is bounded above by every log row seen while polling the log (seen at wall w
// with rig time r: start <= w - r / scale), so the measured latency is an upper bound.
#include <gtest/gtest.h>

#include <chrono>
#include <cmath>
#include <map>
#include <set>
#include <thread>

#include "acquisition_options.hpp"
#include "e2e.hpp"

namespace gonio::test {
namespace {

using Clock = std::chrono::steady_clock;

double seconds(Clock::time_point t) { return std::chrono::duration<double>(t.time_since_epoch()).count(); }

TEST(EstopTiming, EveryAxisStopsWithinOnePollCycleDuringALongMove) {
  RigOptions options;
  options.time_scale = 0.2;
  SimulatedRig rig(options);
  const double scale = options.time_scale;
  // goniod's defaults (acquisition_options.hpp): axes are polled every max(poll_interval, 1 ms of
  // wall time) of rig time near a leg's end; the stop waits for no poll, so one cycle is generous.
  const double poll_interval = goniod::AcquisitionOptions{}.poll_interval;
  const double poll_cycle = std::max(poll_interval, 0.001 * scale);

  const std::int64_t run = submit(rig, plan_text("paper.toml"), "paper.toml");
  ASSERT_GT(run, 0);
  const protocol::Rig config = protocol::load_rig(rig.rig_file());
  std::map<std::string, double> speed;  // deg per rig second
  for (const auto& a : config.axes) speed[a.name] = a.speed * 180.0 / 3.14159265358979323846;

  // Follow the log; the first move of an axis by more than 30 deg from where it was last sent is
  // at least one rig second long (5 wall seconds): estop a fifth of the way into it.
  double start_upper = 1e300;  // upper bound of gonio-sim's clock start, steady seconds
  std::map<std::string, double> last_target;
  std::size_t seen = 0;
  std::optional<CommandLogRow> long_move;
  double move_rig_seconds = 0;  // its length at full speed (a lower bound: acceleration adds to it)
  const auto deadline = Clock::now() + std::chrono::seconds(120);
  while (!long_move) {
    ASSERT_LT(Clock::now(), deadline) << "no long move in the command log";
    const auto rows = read_command_log(rig.command_log());
    const double now = seconds(Clock::now());
    for (; seen < rows.size(); ++seen) {
      const auto& row = rows[seen];
      start_upper = std::min(start_upper, now - row.rig_time / scale);
      if (row.kind == "move" && last_target.count(row.axis) &&
          std::abs(row.target_deg - last_target[row.axis]) > 30.0 && !long_move) {
        long_move = row;
        move_rig_seconds = std::abs(row.target_deg - last_target[row.axis]) / speed[row.axis];
      }
      if (row.kind == "move" || row.kind == "home") last_target[row.axis] = row.target_deg;
    }
    if (!long_move) std::this_thread::sleep_for(std::chrono::milliseconds(1));  // polling the log file
  }
  // Well inside the move: a fifth of its length after it was commanded.
  while ((seconds(Clock::now()) - start_upper) * scale < long_move->rig_time + move_rig_seconds / 5)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));

  const double sent = seconds(Clock::now());
  auto [status, body] = rig.post("/v1/estop", nlohmann::json::object());
  ASSERT_EQ(status, 200) << body.dump();
  const double sent_rig_lower = (sent - start_upper) * scale;  // the request's rig time is at least this
  rig.wait_for_run_state(run, {"paused"}, 60);

  std::map<std::string, CommandLogRow> stop_of;
  bool moved_after = false;
  for (const auto& row : read_command_log(rig.command_log())) {
    if (row.rig_time < long_move->rig_time) continue;
    if ((row.kind == "estop" || row.kind == "stop") && !stop_of.count(row.axis)) stop_of[row.axis] = row;
    if (!stop_of.empty() && (row.kind == "move" || row.kind == "home")) moved_after = true;
  }
  double worst = 0;
  for (const auto& a : config.axes) {
    SCOPED_TRACE(a.name);
    ASSERT_TRUE(stop_of.count(a.name)) << "axis " << a.name << " got no stop";
    const double latency = stop_of[a.name].rig_time - sent_rig_lower;  // an upper bound
    worst = std::max(worst, latency);
    EXPECT_LE(latency, poll_cycle * timing_slowdown())  // stretched under ThreadSanitizer
        << "estop reached " << a.name << " " << latency << " rig s after the request";
  }
  // The long move was cut short: its axis came to rest before its target.
  const auto& cut = stop_of[long_move->axis];
  EXPECT_GT(std::abs(cut.target_deg - long_move->target_deg), 1.0)
      << long_move->axis << " reached its target " << long_move->target_deg << " anyway (rest " << cut.target_deg << ")";
  EXPECT_FALSE(moved_after) << "an axis was commanded after the emergency stop";
  // The run is held (paused, estopped): nothing moves it until an operator resumes (which re-homes).
  auto [st, s] = rig.get("/v1/status");
  EXPECT_TRUE(s.value("estopped", false)) << s.dump();
  RecordProperty("worst_latency_rig_s", std::to_string(worst));
  std::printf("estop during a %.2f rig s move of %s to %.2f deg (at rest at %.2f deg): every axis stopped within "
              "%.4f rig s of the request (bound: one poll cycle, %.4f rig s = %.0f ms wall at time scale %g)\n",
              move_rig_seconds, long_move->axis.c_str(), long_move->target_deg, cut.target_deg, worst, poll_cycle,
              poll_cycle / scale * 1000, scale);
}

}  // namespace
}  // namespace gonio::test
