// The sample store: SQLite in WAL mode, schema versioned with user_version and migrated forward.
// Every sample commits in one transaction with its run's cursor, so a restart resumes at the first
// missing point with nothing lost and nothing stored twice. Raw signals are kept: BSDF can always
// be recomputed. Every statement is prepared; no SQL is built from strings.
#pragma once

#include <cstdint>
#include <initializer_list>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include "gonio/daemon/run_state.hpp"

namespace gonio::daemon {

// A SQLite failure, translated once: the native result code and its text are kept.
class StoreError : public std::runtime_error {
 public:
  StoreError(const std::string& what, int sqlite_code, std::string sqlite_text);
  int sqlite_code() const { return code_; }
  const std::string& sqlite_text() const { return text_; }
  // Disk full, I/O errors and busy locks may pass (free space, retry); constraint errors do not.
  bool retryable() const;
  bool duplicate() const;  // a sample for this point is already stored

 private:
  int code_;
  std::string text_;
};

class RunNotRunning : public StoreError {
 public:
  RunNotRunning(const std::string& what, RunState found) : StoreError(what, 0, "run not running"), found_(found) {}
  RunState found() const { return found_; }
 private:
  RunState found_;
};
struct TransitionResult {
  bool applied = false;
  RunState found = RunState::queued;
  std::int64_t event_id = 0;
};

struct PlannedPoint {
  std::int64_t index = 0;        // order of measurement
  double theta_i = 0, theta_o = 0, phi_o = 0;  // degrees (signed, per docs/geometry.md)
  std::string lit_from;          // air | glass
  std::string side;              // reflection | transmission
  std::string axes_json;         // axis targets, degrees, {"sample":..,"detector":..}
  bool masked = false;           // blocked by the geometry: stored, never measured
  std::string mask_reason;
};

struct NewRun {
  std::string plan_name;
  std::string plan_toml;         // the plan as submitted
  std::string rig_toml;          // snapshot of the rig file
  std::string sample_json;       // sample metadata (name, index, lit_from, ...)
  std::string software_version;
  double estimated_rig_time = 0; // seconds
  std::vector<PlannedPoint> points;
};

struct RunRecord {
  std::int64_t id = 0;
  std::string created_at, updated_at;  // ISO 8601 UTC
  RunState state = RunState::queued;
  std::string reason;                  // why paused, suspended, failed
  std::string plan_name, plan_toml, rig_toml, sample_json, software_version;
  double estimated_rig_time = 0;
  std::int64_t cursor = 0;             // first point index not yet measured
  std::int64_t point_count = 0;
  std::int64_t sample_count = 0;
};
using RunSummary = RunRecord;

// Quality flags of a sample (bit field, stored as an integer).
enum SampleFlag : std::uint32_t {
  kFlagOverload = 1u << 0,
  kFlagBelowFloor = 1u << 1,
  kFlagRetaken = 1u << 2,       // measured again after an interruption
  kFlagPositionError = 1u << 3, // read-back angle outside the in-position window
  kFlagFaulted = 1u << 4,       // a device fault happened during the point
  kFlagMasked = 1u << 5,
};

struct SampleRecord {
  std::int64_t run_id = 0;
  std::int64_t point_index = 0;
  double rig_time = 0;            // seconds, simulator or wall clock of the rig
  double raw_signal = 0;          // amperes, mean of repeats
  double raw_std = 0;             // amperes, spread of repeats
  int repeats = 1;
  int range = 0;
  double gain = 1;
  std::int64_t dark_id = 0;       // the dark and reference readings used
  std::int64_t reference_id = 0;
  double bsdf = 0;                // 1/sr
  double bsdf_sigma = 0;          // 1/sr, standard uncertainty
  double cos_corrected = 0;       // bsdf * cos theta_o
  std::string readback_json;      // encoder read-back angles, degrees
  int retries = 0;
  double position_error = 0;      // degrees, largest axis deviation
  std::uint32_t flags = 0;
  std::string taken_at;           // filled by the store
};

struct ReferenceRecord {
  std::int64_t id = 0;
  std::int64_t run_id = 0;
  std::string kind;               // reference | dark
  double rig_time = 0;
  double signal = 0, signal_std = 0;
  int range = 0;
  double gain = 1;
  int repeats = 0;            // readings averaged (0 in runs stored before schema 2)
  // A reference's u(N_i) / N_i (reduction.hpp (R3)): the error its samples share, which the fit
  // puts in the scale's uncertainty (fit_input). 0 for darks and before schema 2.
  double relative_sigma = 0;
  std::string taken_at;
};

// Now, as ISO 8601 UTC with milliseconds ("2026-12-13T07:48:12.838Z"): the form the store writes
// its own timestamps in, for records that travel before they are stored (live events).
std::string utc_timestamp();

struct EventRecord {
  std::int64_t id = 0;
  std::int64_t run_id = 0;        // 0: not tied to a run (estop, daemon start)
  std::string at;
  std::string kind;               // command, state, fault, point, ...
  std::string message;
  std::string data_json;
};

struct FitRecord {
  std::int64_t id = 0;
  std::int64_t run_id = 0;
  std::string created_at;
  std::string settings_json;      // everything needed to reproduce the fit
  std::string result_json;
};

class Store {
 public:
  static constexpr int kSchemaVersion = 2;

  // Opens (creating if needed) and migrates forward; refuses a database from a newer version.
  explicit Store(const std::string& path);
  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  int schema_version() const;

  std::int64_t create_run(const NewRun& run);  // run and its planned points, one transaction
  std::optional<RunRecord> run(std::int64_t id) const;
  std::vector<RunRecord> runs() const;
  std::vector<PlannedPoint> planned_points(std::int64_t run_id) const;
  // With `event`, the state and the event announcing it commit together (a reader that sees the
  // new state sees its event too); the event's id is returned, else 0.
  std::int64_t set_state(std::int64_t run_id, RunState state, const std::string& reason,
                         const EventRecord* event = nullptr);
  TransitionResult transition(std::int64_t run_id, RunTransition t, const std::string& reason,
                              const EventRecord* event = nullptr);
  std::vector<RunSummary> runs_in_states(std::initializer_list<RunState> states) const;
  std::vector<EventRecord> events_after(std::int64_t after_id, std::size_t limit) const;
  std::int64_t last_event_id() const;

  // Stores a sample and advances the run's cursor past it, atomically. A second sample for the
  // same point throws StoreError with duplicate() true and changes nothing.
  // With `event`, the event is appended in the same transaction (one disk sync per point) and
  // its id returned; else 0.
  std::int64_t commit_sample(const SampleRecord& sample, std::int64_t next_cursor,
                             const EventRecord* event = nullptr);
  std::vector<SampleRecord> samples(std::int64_t run_id) const;

  std::int64_t add_reference(const ReferenceRecord& reference);
  std::vector<ReferenceRecord> references(std::int64_t run_id) const;

  std::int64_t append_event(const EventRecord& event);  // append-only
  // The run's events after `after_id`, in order; of one kind only when `kind` is not empty.
  std::vector<EventRecord> events(std::int64_t run_id, std::int64_t after_id = 0,
                                  const std::string& kind = "") const;

  std::int64_t add_fit(const FitRecord& fit);
  std::vector<FitRecord> fits(std::int64_t run_id) const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gonio::daemon
