// The sample store: SQLite in WAL mode, schema versioned with user_version and migrated forward.
// Every sample commits in one transaction with its run's cursor, so a restart resumes at the first
// missing point with nothing lost and nothing stored twice. Raw signals are kept: BSDF can always
// be recomputed. Every statement is prepared; no value is ever spliced into SQL text.
// Writes take one read-write connection under a mutex; reads take read-only connections of
// their own, so a long read (a page of samples for the API) never delays a sample's commit.
#pragma once

#include <cstddef>
#include <cstdint>
#include <functional>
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
  struct Plain {};  // a refusal of the store's own (no SQLite failure): `what` is the whole message
  StoreError(Plain, const std::string& what, int sqlite_code);
  int sqlite_code() const { return code_; }
  const std::string& sqlite_text() const { return text_; }
  // Disk full, I/O errors and busy locks may pass (free space, retry); constraint errors do not.
  bool retryable() const;
  bool duplicate() const;  // a sample for this point is already stored

 private:
  int code_;
  std::string text_;
};

// A sample refused because its run is not `running` (aborted, paused, ... meanwhile): nothing of
// it was stored. Not retryable: the run's state, not the database, is in the way.
class RunNotRunning : public StoreError {
 public:
  RunNotRunning(std::int64_t run_id, std::int64_t point_index, RunState found);
  std::int64_t run_id() const { return run_id_; }
  RunState found() const { return found_; }

 private:
  std::int64_t run_id_;
  RunState found_;
};

// The outcome of Store::transition.
struct TransitionResult {
  bool applied = false;
  RunState found = RunState::queued;  // the state before the attempt (the refusal names it)
  std::int64_t event_id = 0;          // of `event` when applied and given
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

// A run as lists show it: everything but the texts (plan, rig snapshot, sample metadata), which
// only RunRecord carries. Counts are stored with the run, so a list reads no sample or point.
struct RunSummary {
  std::int64_t id = 0;
  std::string created_at, updated_at;  // ISO 8601 UTC
  RunState state = RunState::queued;
  std::string reason;                  // why paused, suspended, failed
  std::string plan_name, software_version;
  double estimated_rig_time = 0;
  std::int64_t cursor = 0;             // first point index not yet measured
  std::int64_t point_count = 0;        // planned points, masked ones included
  std::int64_t sample_count = 0;       // stored samples: equals the cursor (one row per point, in order)
};

struct RunRecord : RunSummary {
  std::string plan_toml, rig_toml, sample_json;
};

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

// Options in: the read connections' cap. validate() is empty when they are usable.
struct StoreOptions {
  // Read-only connections for the const methods, opened on demand, one per concurrent reader;
  // a reader beyond the cap waits for one to come back. 16: more than goniod's HTTP threads (8)
  // plus its engine and fitter, so in practice no reader waits; each costs its page cache.
  std::size_t max_readers = 16;
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// The read connections now.
struct ReaderStats {
  std::size_t opened = 0;   // opened so far, at most max_readers; kept open for the next reader
  std::size_t in_use = 0;   // leased to a read under way
  std::size_t waiting = 0;  // reads waiting for one (every connection in use, the cap reached)
};

// One query's plan (EXPLAIN QUERY PLAN), for the test that every per-run lookup uses an index.
struct QueryPlan {
  std::string name, sql, plan;  // plan: the detail lines, one per line
};

// Writes go through one read-write connection under a mutex; the const methods read through a
// small pool of read-only connections (WAL: a reader sees the last commit and never waits for
// the writer, nor the writer for it). Every method may be called from any thread.
class Store {
 public:
  static constexpr int kSchemaVersion = 3;

  // Opens (creating if needed) and migrates forward; refuses a database from a newer version.
  explicit Store(const std::string& path, StoreOptions options = {});
  ~Store();
  Store(const Store&) = delete;
  Store& operator=(const Store&) = delete;

  int schema_version() const;

  std::int64_t create_run(const NewRun& run);  // run and its planned points, one transaction, queued
  std::optional<RunRecord> run(std::int64_t id) const;
  // Runs with id > after_id, by id, at most `limit`.
  std::vector<RunSummary> runs(std::int64_t after_id, std::size_t limit) const;
  // One run without its plan, rig and sample texts (the existence checks of every request).
  std::optional<RunSummary> run_summary(std::int64_t id) const;
  // Every run in one of `states`, by id (the scheduler's question; an index on the state).
  std::vector<RunSummary> runs_in_states(std::initializer_list<RunState> states) const;
  std::vector<PlannedPoint> planned_points(std::int64_t run_id) const;
  // The planned points first_index <= index <= last_index (a page of samples' geometry).
  std::vector<PlannedPoint> planned_points(std::int64_t run_id, std::int64_t first_index,
                                           std::int64_t last_index) const;

  // One compare-and-set: UPDATE runs SET state = to, reason = ? WHERE id = ? AND state IN (from...);
  // when applied and `event` is given, the event is appended in the same transaction (a reader
  // that sees the new state sees its event too). Not applied: nothing written, `found` says why.
  // Throws StoreError on a SQLite failure and for a missing run.
  TransitionResult transition(std::int64_t run_id, RunTransition t, const std::string& reason,
                              const EventRecord* event = nullptr);

  // Stores a sample and advances the run's cursor past it, atomically, while the run is
  // `running`: otherwise nothing is stored and RunNotRunning (carrying the state found) is
  // thrown. A second sample for the same point throws StoreError with duplicate() true and
  // changes nothing. With `event`, the event is appended in the same transaction (one disk sync
  // per point) and its id returned; else 0.
  std::int64_t commit_sample(const SampleRecord& sample, std::int64_t next_cursor,
                             const EventRecord* event = nullptr);
  std::vector<SampleRecord> samples(std::int64_t run_id) const;  // every one, by point
  // Samples with point index > after_point (-1: from the first), by point, at most `limit`.
  std::vector<SampleRecord> samples(std::int64_t run_id, std::int64_t after_point, std::size_t limit) const;
  // The same page, each sample handed to `visit` while its read transaction is open (no copy of
  // the page). The read holds one read connection, never the writer's lock: commits go on
  // meanwhile (the read sees the database as it was when it began).
  void visit_samples(std::int64_t run_id, std::int64_t after_point, std::size_t limit,
                     const std::function<void(const SampleRecord&)>& visit) const;

  std::int64_t add_reference(const ReferenceRecord& reference);
  std::vector<ReferenceRecord> references(std::int64_t run_id) const;

  std::int64_t append_event(const EventRecord& event);  // append-only
  // The run's events after `after_id`, in order; of one kind only when `kind` is not empty.
  std::vector<EventRecord> events(std::int64_t run_id, std::int64_t after_id = 0,
                                  const std::string& kind = "") const;
  // A page of them: at most `limit`.
  std::vector<EventRecord> events(std::int64_t run_id, std::int64_t after_id, std::size_t limit) const;
  // Every run's events (and those of no run) after `after_id`, in id order, at most `limit`: the
  // live stream's catch-up.
  std::vector<EventRecord> events_after(std::int64_t after_id, std::size_t limit) const;
  // The largest event id stored (0: none): where a live buffer started after a restart begins.
  std::int64_t last_event_id() const;

  std::int64_t add_fit(const FitRecord& fit);
  std::vector<FitRecord> fits(std::int64_t run_id) const;

  // The plans of the per-run queries above, as SQLite would run them now.
  std::vector<QueryPlan> query_plans() const;
  ReaderStats reader_stats() const;

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gonio::daemon
