// Scripted faults (design.md example 3). A fault script is a TOML file of [[fault]] tables:
//
//   [[fault]]
//   kind = "modbus.timeout"  # see FaultKind below for every kind (modbus.lost_reply: carried out, no reply)
//   unit = 1                 # Modbus unit id / axis (omit: any unit); ignored for detector kinds
//   after = 20               # the fault first fires at the (after+1)-th event of its site
//   count = 3                # fires this many times in a row (default 1)
//   probability = 0.0        # instead of after/count: each event fires with this chance (seeded)
//   code = 6                 # Modbus exception code (modbus.exception), default 4
//   duration = 2.0           # rig seconds (detector.disconnect, detector.power_cycle), default 1
//   rate = 0.05              # source.drift: fractional power change per rig hour
//   alarm = "over_current"   # axis.alarm: an alarm bit of the axis's profile ([alarm_bits] key)
//
// Sites count their own events: a Modbus request to a unit (modbus.*), a move command to an axis
// (axis.*: reboot, stall, limit, alarm fire halfway through the (after+1)-th move command; homing
// does not count), a detector query (detector.*). A fault with a unit counts that unit's events;
// one without counts every event of its site. probability excludes after/count. When several
// faults match one event the first in file order fires. Keys a kind does not use are refused.
// The same script and seed give the same faults, however the units' events interleave.
#pragma once

#include <cstdint>
#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "gonio/protocol/toml_reader.hpp"

namespace gonio::sim {

// A refusal of a fault script, "FILE:LINE:COL: what is wrong (what to do)" (the one TOML reader's
// format); a std::runtime_error like every TomlError.
class FaultScriptError : public protocol::TomlError {
 public:
  explicit FaultScriptError(const protocol::TomlError& error) : TomlError(error) {}
};

enum class FaultKind {
  modbus_timeout,      // request swallowed, no reply
  modbus_crc,          // reply with a corrupted CRC (RTU) / garbled frame (TCP)
  modbus_exception,    // exception reply with `code`
  modbus_drop,         // TCP connection closed by the server
  modbus_lost_reply,   // the request is carried out, its reply is lost (the master times out)
  axis_reboot,         // controller reboots mid-move: position and homing lost
  axis_stall,          // the motor stalls mid-move: stall fault bit, axis stops
  axis_limit,          // a hard limit switch trips mid-move
  axis_alarm,          // the controller raises its alarm `alarm` mid-move and stops (Applied Motion)
  detector_disconnect, // the detector goes away for `duration` rig seconds
  detector_garble,     // one reply is garbled
  detector_truncate,   // one reply is cut short (no terminator)
  detector_saturate,   // readings overload (a Keithley or Thorlabs twin: the over-range code)
  detector_zero_lost,  // a Keithley's zero correction stops matching its input offset
  detector_power_cycle,// the meter loses power: no reply, settings lost, quiet for `duration`
  source_drift,        // source power drifts by `rate` per rig hour
};

enum class FaultSite { modbus, axis, detector, source };

struct Fault {
  FaultKind kind{};
  std::optional<int> unit;
  std::int64_t after = 0;
  std::int64_t count = 1;
  double probability = 0.0;
  int code = 4;
  double duration = 1.0;
  double rate = 0.0;
  std::string alarm;  // axis.alarm: the profile's alarm_bits key, e.g. "over_current"
};

FaultSite site_of(FaultKind kind);
std::optional<FaultKind> fault_kind_from_string(const std::string& name);
const char* to_string(FaultKind kind);

class FaultScript {
 public:
  FaultScript() = default;  // no faults
  FaultScript(std::vector<Fault> faults, std::uint64_t seed);
  FaultScript(FaultScript&& other) noexcept;  // not thread-safe against the moved-from script
  FaultScript& operator=(FaultScript&& other) noexcept;

  // Parses a script file; throws FaultScriptError naming FILE:LINE:COL and what is wrong.
  static FaultScript load(const std::string& path, std::uint64_t seed);
  static FaultScript parse(const std::string& text, const std::string& source_name,
                           std::uint64_t seed);

  // Counts one event at `site` for `unit` (-1: no unit) and returns the fault that fires on it.
  std::optional<Fault> on_event(FaultSite site, int unit);

  // The drift rate of source power per rig hour (0 when none is scripted).
  double source_drift_rate() const;

  const std::vector<Fault>& faults() const { return faults_; }

  // What the script saw, for gonio-sim's final line: the events counted at each site ("modbus.1"
  // the requests to unit 1, "axis.2" the moves of unit 2, "detector" the queries; where to put
  // an `after`), and how many times each fault fired, in file order. Empty without faults.
  std::map<std::string, std::int64_t> event_counts() const;
  std::vector<std::int64_t> fired() const;

 private:
  // Counts per (site, unit); unit -1 holds the count of all events of the site, which faults
  // without a unit use. Probability draws hash (seed, fault, unit, event number), so they do
  // not depend on how the events of different units interleave.
  std::int64_t next_count(FaultSite site, int unit);
  std::vector<Fault> faults_;
  std::vector<std::int64_t> fired_;  // per fault: how many times it fired
  std::map<std::pair<int, int>, std::int64_t> counters_;
  std::uint64_t seed_ = 0;
  mutable std::mutex mutex_;
};

}  // namespace gonio::sim
