#include "gonio/daemon/store.hpp"

#include <cstdio>
#include <ctime>
#include <chrono>
#include <sqlite3.h>

#include <algorithm>
#include <array>
#include <condition_variable>
#include <limits>
#include <mutex>
#include <string_view>

namespace gonio::daemon {

StoreError::StoreError(const std::string& what, int sqlite_code, std::string sqlite_text)
    : std::runtime_error(what + ": " + sqlite_text + " (SQLite code " + std::to_string(sqlite_code) +
                         ")"),
      code_(sqlite_code),
      text_(std::move(sqlite_text)) {}

StoreError::StoreError(Plain, const std::string& what, int sqlite_code)
    : std::runtime_error(what), code_(sqlite_code) {}

RunNotRunning::RunNotRunning(std::int64_t run_id, std::int64_t point_index, RunState found)
    : StoreError(Plain{},
                 "run " + std::to_string(run_id) + " is " + to_string(found) + ", not running: the sample of point " +
                     std::to_string(point_index) + " was not stored",
                 0),
      run_id_(run_id),
      found_(found) {}

std::optional<std::string> StoreOptions::validate() const {
  if (max_readers < 1 || max_readers > 64) return "max_readers must be in [1, 64], not " + std::to_string(max_readers);
  return std::nullopt;
}

bool StoreError::retryable() const {
  const int primary = code_ & 0xff;
  return primary == SQLITE_FULL || primary == SQLITE_IOERR || primary == SQLITE_BUSY ||
         primary == SQLITE_LOCKED;
}

bool StoreError::duplicate() const {
  return code_ == SQLITE_CONSTRAINT_PRIMARYKEY || code_ == SQLITE_CONSTRAINT_UNIQUE;
}

namespace {

// Schema migrations, applied in order; user_version counts how many have run.
constexpr std::array<const char*, 3> kMigrations = {R"sql(
CREATE TABLE runs (
  id INTEGER PRIMARY KEY,
  created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
  updated_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
  state TEXT NOT NULL,
  reason TEXT NOT NULL DEFAULT '',
  plan_name TEXT NOT NULL,
  plan_toml TEXT NOT NULL,
  rig_toml TEXT NOT NULL,
  sample_json TEXT NOT NULL,
  software_version TEXT NOT NULL,
  estimated_rig_time REAL NOT NULL,
  cursor INTEGER NOT NULL DEFAULT 0
);
CREATE TABLE planned_points (
  run_id INTEGER NOT NULL REFERENCES runs(id),
  idx INTEGER NOT NULL,
  theta_i REAL NOT NULL, theta_o REAL NOT NULL, phi_o REAL NOT NULL,
  lit_from TEXT NOT NULL, side TEXT NOT NULL,
  axes_json TEXT NOT NULL,
  masked INTEGER NOT NULL, mask_reason TEXT NOT NULL,
  PRIMARY KEY (run_id, idx)
);
CREATE TABLE samples (
  run_id INTEGER NOT NULL,
  point_idx INTEGER NOT NULL,
  taken_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
  rig_time REAL NOT NULL,
  raw_signal REAL NOT NULL, raw_std REAL NOT NULL, repeats INTEGER NOT NULL,
  range INTEGER NOT NULL, gain REAL NOT NULL,
  dark_id INTEGER NOT NULL, reference_id INTEGER NOT NULL,
  bsdf REAL NOT NULL, bsdf_sigma REAL NOT NULL, cos_corrected REAL NOT NULL,
  readback_json TEXT NOT NULL,
  retries INTEGER NOT NULL, position_error REAL NOT NULL, flags INTEGER NOT NULL,
  PRIMARY KEY (run_id, point_idx),
  FOREIGN KEY (run_id, point_idx) REFERENCES planned_points(run_id, idx)
);
CREATE TABLE readings (
  id INTEGER PRIMARY KEY,
  run_id INTEGER NOT NULL REFERENCES runs(id),
  kind TEXT NOT NULL CHECK (kind IN ('reference', 'dark')),
  taken_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
  rig_time REAL NOT NULL, signal REAL NOT NULL, signal_std REAL NOT NULL,
  range INTEGER NOT NULL, gain REAL NOT NULL
);
CREATE TABLE events (
  id INTEGER PRIMARY KEY AUTOINCREMENT,
  run_id INTEGER NOT NULL,
  at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
  kind TEXT NOT NULL, message TEXT NOT NULL, data_json TEXT NOT NULL
);
CREATE TRIGGER events_append_only_update BEFORE UPDATE ON events
  BEGIN SELECT RAISE(ABORT, 'the event log is append-only'); END;
CREATE TRIGGER events_append_only_delete BEFORE DELETE ON events
  BEGIN SELECT RAISE(ABORT, 'the event log is append-only'); END;
CREATE TABLE fits (
  id INTEGER PRIMARY KEY,
  run_id INTEGER NOT NULL REFERENCES runs(id),
  created_at TEXT NOT NULL DEFAULT (strftime('%Y-%m-%dT%H:%M:%fZ','now')),
  settings_json TEXT NOT NULL, result_json TEXT NOT NULL
);
)sql",
    // 2: a reading's repeats and a reference's relative uncertainty, for the fit's scale.
    R"sql(
ALTER TABLE readings ADD COLUMN repeats INTEGER NOT NULL DEFAULT 0;
ALTER TABLE readings ADD COLUMN relative_sigma REAL NOT NULL DEFAULT 0;
)sql",
    // 3: the store at scale. A run keeps its point and sample counts (a list reads no sample),
    // and every per-run lookup has its index (Store::query_plans shows each query's plan).
    R"sql(
ALTER TABLE runs ADD COLUMN point_count INTEGER NOT NULL DEFAULT 0;
ALTER TABLE runs ADD COLUMN sample_count INTEGER NOT NULL DEFAULT 0;
UPDATE runs SET point_count = (SELECT COUNT(*) FROM planned_points p WHERE p.run_id = runs.id),
                sample_count = (SELECT COUNT(*) FROM samples s WHERE s.run_id = runs.id);
CREATE INDEX runs_by_state ON runs(state, id);
CREATE INDEX events_by_run ON events(run_id, id);
CREATE INDEX events_by_run_kind ON events(run_id, kind, id);
CREATE INDEX readings_by_run ON readings(run_id, id);
CREATE INDEX fits_by_run ON fits(run_id, id);
)sql"};

}  // namespace

namespace {

// One SQLite connection; its errors are translated here, once, with the native code and text.
struct Connection {
  sqlite3* db = nullptr;
  Connection() = default;
  Connection(const Connection&) = delete;
  Connection& operator=(const Connection&) = delete;
  ~Connection() {
    if (db) sqlite3_close_v2(db);
  }

  [[noreturn]] void fail(const std::string& what, int code) const {
    const int extended = sqlite3_extended_errcode(db);
    throw StoreError(what, extended ? extended : code, sqlite3_errmsg(db));
  }

  void exec(const char* sql, const char* what) const {
    char* message = nullptr;
    const int rc = sqlite3_exec(db, sql, nullptr, nullptr, &message);
    if (rc != SQLITE_OK) {
      std::string text = message ? message : sqlite3_errstr(rc);
      sqlite3_free(message);
      throw StoreError(what, sqlite3_extended_errcode(db), text);
    }
  }

  // Opens `path` with `flags`; the message says what to check when it cannot.
  void open(const std::string& path, int flags) {
    const int rc = sqlite3_open_v2(path.c_str(), &db, flags, nullptr);
    if (rc != SQLITE_OK) {
      const std::string text = db ? sqlite3_errmsg(db) : sqlite3_errstr(rc);
      sqlite3_close(db);
      db = nullptr;
      throw StoreError("open database " + path + " (check the path and its permissions)", rc, text);
    }
    sqlite3_extended_result_codes(db, 1);
    // Other processes (an operator's sqlite3, a test reading goniod's file) may hold a lock briefly.
    sqlite3_busy_timeout(db, 5000);
  }
};

// A prepared statement with positional binds; finalized on scope exit.
class Statement {
 public:
  Statement(const Connection& c, std::string_view sql) : c_(c) {
    const int rc = sqlite3_prepare_v2(c.db, sql.data(), static_cast<int>(sql.size()), &stmt_, nullptr);
    if (rc != SQLITE_OK) c.fail("prepare " + std::string(sql.substr(0, 40)), rc);
  }
  ~Statement() { sqlite3_finalize(stmt_); }
  Statement(const Statement&) = delete;
  Statement& operator=(const Statement&) = delete;

  Statement& bind(int i, std::int64_t v) { return check(sqlite3_bind_int64(stmt_, i, v)); }
  Statement& bind(int i, int v) { return check(sqlite3_bind_int(stmt_, i, v)); }
  Statement& bind(int i, double v) { return check(sqlite3_bind_double(stmt_, i, v)); }
  Statement& bind(int i, const std::string& v) {
    return check(sqlite3_bind_text(stmt_, i, v.data(), static_cast<int>(v.size()), SQLITE_TRANSIENT));
  }
  // A LIMIT: SQLite's is a signed 64-bit number.
  Statement& bind_limit(int i, std::size_t limit) {
    const auto max = static_cast<std::size_t>(std::numeric_limits<std::int64_t>::max());
    return bind(i, static_cast<std::int64_t>(std::min(limit, max)));
  }
  // True while there is a row; throws on error.
  bool step(const char* what) {
    const int rc = sqlite3_step(stmt_);
    if (rc == SQLITE_ROW) return true;
    if (rc == SQLITE_DONE) return false;
    c_.fail(what, rc);
  }
  void reset() {
    sqlite3_reset(stmt_);
    sqlite3_clear_bindings(stmt_);
  }
  std::int64_t i64(int c) const { return sqlite3_column_int64(stmt_, c); }
  double real(int c) const { return sqlite3_column_double(stmt_, c); }
  std::string text(int c) const {
    const auto* p = reinterpret_cast<const char*>(sqlite3_column_text(stmt_, c));
    return p ? std::string(p, static_cast<size_t>(sqlite3_column_bytes(stmt_, c))) : std::string();
  }

 private:
  Statement& check(int rc) {
    if (rc != SQLITE_OK) c_.fail("bind", rc);
    return *this;
  }
  const Connection& c_;
  sqlite3_stmt* stmt_ = nullptr;
};

// BEGIN IMMEDIATE ... COMMIT, rolled back if the scope is left without commit().
class Transaction {
 public:
  explicit Transaction(Connection& c) : c_(c) { c_.exec("BEGIN IMMEDIATE", "begin"); }
  ~Transaction() {
    if (!done_) sqlite3_exec(c_.db, "ROLLBACK", nullptr, nullptr, nullptr);
  }
  Transaction(const Transaction&) = delete;
  Transaction& operator=(const Transaction&) = delete;
  void commit() {
    c_.exec("COMMIT", "commit");
    done_ = true;
  }

 private:
  Connection& c_;
  bool done_ = false;
};

constexpr const char* kNow = "strftime('%Y-%m-%dT%H:%M:%fZ','now')";

// ---- The queries: named, so query_plans() explains exactly what the methods run. ----

#define GONIO_RUN_SUMMARY_COLUMNS                                                                 \
  "id, created_at, updated_at, state, reason, plan_name, software_version, estimated_rig_time, " \
  "cursor, point_count, sample_count"
constexpr const char* kRunById =
    "SELECT " GONIO_RUN_SUMMARY_COLUMNS ", plan_toml, rig_toml, sample_json FROM runs WHERE id = ?";
constexpr const char* kRunsPage = "SELECT " GONIO_RUN_SUMMARY_COLUMNS " FROM runs WHERE id > ? ORDER BY id LIMIT ?";
constexpr const char* kRunSummary = "SELECT " GONIO_RUN_SUMMARY_COLUMNS " FROM runs WHERE id = ?";
constexpr const char* kRunsInStatesHead = "SELECT " GONIO_RUN_SUMMARY_COLUMNS " FROM runs WHERE state IN (";
#undef GONIO_RUN_SUMMARY_COLUMNS
constexpr const char* kRunState = "SELECT state FROM runs WHERE id = ?";
#define GONIO_PLANNED_COLUMNS \
  "SELECT idx, theta_i, theta_o, phi_o, lit_from, side, axes_json, masked, mask_reason FROM planned_points "
constexpr const char* kPlannedPoints = GONIO_PLANNED_COLUMNS "WHERE run_id = ? ORDER BY idx";
constexpr const char* kPlannedRange = GONIO_PLANNED_COLUMNS "WHERE run_id = ? AND idx BETWEEN ? AND ? ORDER BY idx";
#undef GONIO_PLANNED_COLUMNS
constexpr const char* kSamplesPage =
    "SELECT run_id, point_idx, rig_time, raw_signal, raw_std, repeats, range, gain, dark_id, reference_id, bsdf, "
    "bsdf_sigma, cos_corrected, readback_json, retries, position_error, flags, taken_at FROM samples "
    "WHERE run_id = ? AND point_idx > ? ORDER BY point_idx LIMIT ?";
constexpr const char* kReadings =
    "SELECT id, run_id, kind, rig_time, signal, signal_std, range, gain, taken_at, repeats, relative_sigma "
    "FROM readings WHERE run_id = ? ORDER BY id";
#define GONIO_EVENT_COLUMNS "SELECT id, run_id, at, kind, message, data_json FROM events "
constexpr const char* kEventsPage = GONIO_EVENT_COLUMNS "WHERE run_id = ? AND id > ? ORDER BY id LIMIT ?";
constexpr const char* kEventsOfKind = GONIO_EVENT_COLUMNS "WHERE run_id = ? AND kind = ? AND id > ? ORDER BY id";
constexpr const char* kEventsAfter = GONIO_EVENT_COLUMNS "WHERE id > ? ORDER BY id LIMIT ?";
#undef GONIO_EVENT_COLUMNS
constexpr const char* kFits =
    "SELECT id, run_id, created_at, settings_json, result_json FROM fits WHERE run_id = ? ORDER BY id";

// "SELECT ... WHERE state IN (?,?,?) ORDER BY id": one placeholder per state, values bound.
std::string runs_in_states_sql(std::size_t count) {
  std::string sql = kRunsInStatesHead;
  for (std::size_t k = 0; k < count; ++k) sql += k ? ",?" : "?";
  return sql + ") ORDER BY id";
}

RunState state_of(const std::string& text) {
  // Only the store writes the column, from the enum; a foreign value reads as failed, not a crash.
  return run_state_from_string(text).value_or(RunState::failed);
}

template <class S>
void read_summary(const S& s, RunSummary& r) {
  r.id = s.i64(0);
  r.created_at = s.text(1);
  r.updated_at = s.text(2);
  r.state = state_of(s.text(3));
  r.reason = s.text(4);
  r.plan_name = s.text(5);
  r.software_version = s.text(6);
  r.estimated_rig_time = s.real(7);
  r.cursor = s.i64(8);
  r.point_count = s.i64(9);
  r.sample_count = s.i64(10);
}

PlannedPoint read_planned(const Statement& s) {
  PlannedPoint p;
  p.index = s.i64(0);
  p.theta_i = s.real(1);
  p.theta_o = s.real(2);
  p.phi_o = s.real(3);
  p.lit_from = s.text(4);
  p.side = s.text(5);
  p.axes_json = s.text(6);
  p.masked = s.i64(7) != 0;
  p.mask_reason = s.text(8);
  return p;
}

SampleRecord read_sample(const Statement& s) {
  SampleRecord x;
  x.run_id = s.i64(0);
  x.point_index = s.i64(1);
  x.rig_time = s.real(2);
  x.raw_signal = s.real(3);
  x.raw_std = s.real(4);
  x.repeats = static_cast<int>(s.i64(5));
  x.range = static_cast<int>(s.i64(6));
  x.gain = s.real(7);
  x.dark_id = s.i64(8);
  x.reference_id = s.i64(9);
  x.bsdf = s.real(10);
  x.bsdf_sigma = s.real(11);
  x.cos_corrected = s.real(12);
  x.readback_json = s.text(13);
  x.retries = static_cast<int>(s.i64(14));
  x.position_error = s.real(15);
  x.flags = static_cast<std::uint32_t>(s.i64(16));
  x.taken_at = s.text(17);
  return x;
}

EventRecord read_event(const Statement& s) {
  EventRecord e;
  e.id = s.i64(0);
  e.run_id = s.i64(1);
  e.at = s.text(2);
  e.kind = s.text(3);
  e.message = s.text(4);
  e.data_json = s.text(5);
  return e;
}

// The read-only connections: one per concurrent reader, opened on demand up to the cap, kept
// for the next reader. A reader beyond the cap waits until one is handed back.
class ReaderPool {
 public:
  ReaderPool(std::string path, std::size_t cap) : path_(std::move(path)), cap_(cap) {}

  class Lease {
   public:
    Lease(ReaderPool& pool, std::unique_ptr<Connection> c) : pool_(pool), c_(std::move(c)) {}
    ~Lease() { pool_.give_back(std::move(c_)); }
    Lease(const Lease&) = delete;
    Lease& operator=(const Lease&) = delete;
    const Connection& operator*() const { return *c_; }

   private:
    ReaderPool& pool_;
    std::unique_ptr<Connection> c_;
  };

  Lease lease() {
    std::unique_lock lock(mutex_);
    ++waiting_;
    returned_.wait(lock, [&] { return !idle_.empty() || opened_ < cap_; });
    --waiting_;
    if (!idle_.empty()) {
      auto c = std::move(idle_.back());
      idle_.pop_back();
      return Lease(*this, std::move(c));
    }
    ++opened_;
    lock.unlock();
    auto c = std::make_unique<Connection>();
    try {
      // Read-only: a reader cannot write by mistake. NOMUTEX: a lease has one thread at a time.
      c->open(path_, SQLITE_OPEN_READONLY | SQLITE_OPEN_NOMUTEX);
    } catch (...) {
      lock.lock();
      --opened_;
      returned_.notify_one();
      throw;
    }
    return Lease(*this, std::move(c));
  }

  ReaderStats stats() const {
    std::lock_guard lock(mutex_);
    return {opened_, opened_ - idle_.size(), waiting_};
  }

 private:
  void give_back(std::unique_ptr<Connection> c) {
    {
      std::lock_guard lock(mutex_);
      idle_.push_back(std::move(c));
    }
    returned_.notify_one();
  }

  const std::string path_;
  const std::size_t cap_;
  mutable std::mutex mutex_;
  std::condition_variable returned_;
  std::vector<std::unique_ptr<Connection>> idle_;
  std::size_t opened_ = 0;
  std::size_t waiting_ = 0;  // readers blocked in lease() (one that need not wait never shows: the lock is held)
};

}  // namespace

struct Store::Impl {
  Impl(const std::string& path, std::size_t max_readers) : readers(path, max_readers) {}
  // Declared first, closed last: the readers go before the writer, whose close checkpoints the WAL.
  Connection writer;
  std::mutex write_mutex;  // a transaction must not interleave with another thread's statements
  ReaderPool readers;

  // The one INSERT into the append-only log; callers hold write_mutex (and maybe a transaction).
  std::int64_t insert_event(const EventRecord& e) {
    Statement s(writer, "INSERT INTO events (run_id, kind, message, data_json) VALUES (?,?,?,?)");
    s.bind(1, e.run_id).bind(2, e.kind).bind(3, e.message);
    s.bind(4, e.data_json.empty() ? std::string("{}") : e.data_json);
    s.step("append event");
    return sqlite3_last_insert_rowid(writer.db);
  }

  // The run's state, read inside the caller's write transaction; throws for a missing run.
  RunState state_in_transaction(std::int64_t run_id, const std::string& doing) {
    Statement s(writer, kRunState);
    s.bind(1, run_id);
    if (!s.step("read run state"))
      throw StoreError(StoreError::Plain{}, "cannot " + doing + " run " + std::to_string(run_id) + ": no such run",
                       SQLITE_NOTFOUND);
    return state_of(s.text(0));
  }
};

namespace {
int user_version(const Connection& c) {
  Statement s(c, "PRAGMA user_version");
  s.step("read schema version");
  return static_cast<int>(s.i64(0));
}
}  // namespace

Store::Store(const std::string& path, StoreOptions options) {
  if (const auto why = options.validate())
    throw StoreError(StoreError::Plain{}, "store options: " + *why, SQLITE_MISUSE);
  // The readers open the file again: an in-memory or temporary database would be another one.
  if (path.empty() || path == ":memory:" || path.rfind("file:", 0) == 0)
    throw StoreError(StoreError::Plain{}, "the store needs a database file path, not '" + path + "'", SQLITE_MISUSE);
  impl_ = std::make_unique<Impl>(path, options.max_readers);
  Connection& w = impl_->writer;
  w.open(path, SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_NOMUTEX);
  // WAL keeps readers off the writer's back; FULL syncs each commit so a stored sample survives
  // power loss, not only a killed process (about 6k commits/s here: far above a sweep's rate).
  w.exec("PRAGMA journal_mode=WAL", "set WAL mode");
  w.exec("PRAGMA synchronous=FULL", "set synchronous");
  w.exec("PRAGMA foreign_keys=ON", "enable foreign keys");

  const int version = user_version(w);
  if (version > static_cast<int>(kMigrations.size())) {
    throw StoreError("database " + path + " has schema version " + std::to_string(version) +
                         ", newer than this goniod knows (" + std::to_string(kMigrations.size()) +
                         "): upgrade goniod or use another --db",
                     SQLITE_MISMATCH, "schema too new");
  }
  for (size_t v = static_cast<size_t>(version); v < kMigrations.size(); ++v) {
    Transaction tx(w);
    w.exec(kMigrations[v], "migrate schema");
    const std::string pragma = "PRAGMA user_version = " + std::to_string(v + 1);
    w.exec(pragma.c_str(), "record schema version");
    tx.commit();
  }
}

Store::~Store() = default;  // Impl closes the connections

int Store::schema_version() const {
  auto c = impl_->readers.lease();
  return user_version(*c);
}

std::int64_t Store::create_run(const NewRun& run) {
  std::lock_guard lock(impl_->write_mutex);
  Connection& w = impl_->writer;
  Transaction tx(w);
  {
    Statement s(w,
                "INSERT INTO runs (state, plan_name, plan_toml, rig_toml, sample_json, software_version, "
                "estimated_rig_time, point_count) VALUES (?,?,?,?,?,?,?,?)");
    s.bind(1, std::string(to_string(RunState::queued)))
        .bind(2, run.plan_name)
        .bind(3, run.plan_toml)
        .bind(4, run.rig_toml)
        .bind(5, run.sample_json)
        .bind(6, run.software_version)
        .bind(7, run.estimated_rig_time)
        .bind(8, static_cast<std::int64_t>(run.points.size()));
    s.step("insert run");
  }
  const std::int64_t id = sqlite3_last_insert_rowid(w.db);
  Statement p(w,
              "INSERT INTO planned_points (run_id, idx, theta_i, theta_o, phi_o, lit_from, "
              "side, axes_json, masked, mask_reason) VALUES (?,?,?,?,?,?,?,?,?,?)");
  for (const PlannedPoint& pt : run.points) {
    p.bind(1, id).bind(2, pt.index).bind(3, pt.theta_i).bind(4, pt.theta_o).bind(5, pt.phi_o);
    p.bind(6, pt.lit_from).bind(7, pt.side).bind(8, pt.axes_json).bind(9, pt.masked ? 1 : 0);
    p.bind(10, pt.mask_reason);
    p.step("insert planned point");
    p.reset();
  }
  tx.commit();
  return id;
}

std::optional<RunRecord> Store::run(std::int64_t id) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kRunById);
  s.bind(1, id);
  if (!s.step("read run")) return std::nullopt;
  RunRecord r;
  read_summary(s, r);
  r.plan_toml = s.text(11);
  r.rig_toml = s.text(12);
  r.sample_json = s.text(13);
  return r;
}

std::optional<RunSummary> Store::run_summary(std::int64_t id) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kRunSummary);
  s.bind(1, id);
  if (!s.step("read run")) return std::nullopt;
  RunSummary out;
  read_summary(s, out);
  return out;
}

std::vector<RunSummary> Store::runs(std::int64_t after_id, std::size_t limit) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kRunsPage);
  s.bind(1, after_id).bind_limit(2, limit);
  std::vector<RunSummary> out;
  while (s.step("list runs")) read_summary(s, out.emplace_back());
  return out;
}

std::vector<RunSummary> Store::runs_in_states(std::initializer_list<RunState> states) const {
  if (states.size() == 0) return {};
  auto c = impl_->readers.lease();
  Statement s(*c, runs_in_states_sql(states.size()));
  int k = 1;
  for (RunState state : states) s.bind(k++, std::string(to_string(state)));
  std::vector<RunSummary> out;
  while (s.step("list runs by state")) read_summary(s, out.emplace_back());
  return out;
}

std::vector<PlannedPoint> Store::planned_points(std::int64_t run_id) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kPlannedPoints);
  s.bind(1, run_id);
  std::vector<PlannedPoint> out;
  while (s.step("list planned points")) out.push_back(read_planned(s));
  return out;
}

std::vector<PlannedPoint> Store::planned_points(std::int64_t run_id, std::int64_t first_index,
                                                std::int64_t last_index) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kPlannedRange);
  s.bind(1, run_id).bind(2, first_index).bind(3, last_index);
  std::vector<PlannedPoint> out;
  while (s.step("list planned points")) out.push_back(read_planned(s));
  return out;
}

TransitionResult Store::transition(std::int64_t run_id, RunTransition t, const std::string& reason,
                                   const EventRecord* event) {
  const TransitionRule& rule = rule_of(t);
  std::lock_guard lock(impl_->write_mutex);
  Connection& w = impl_->writer;
  Transaction tx(w);
  TransitionResult result;
  // What the refusal names; the write lock (BEGIN IMMEDIATE) keeps it until the UPDATE below.
  result.found = impl_->state_in_transaction(run_id, to_string(t));
  {
    // The compare-and-set itself: the WHERE clause decides, not the read above.
    std::string sql = std::string("UPDATE runs SET state = ?, reason = ?, updated_at = ") + kNow +
                      " WHERE id = ? AND state IN (";
    for (std::size_t k = 0; k < rule.from.size(); ++k) sql += k ? ",?" : "?";
    sql += ")";
    Statement s(w, sql);
    s.bind(1, std::string(to_string(rule.to))).bind(2, reason).bind(3, run_id);
    int k = 4;
    for (RunState from : rule.from) s.bind(k++, std::string(to_string(from)));
    s.step("change run state");
    result.applied = sqlite3_changes(w.db) == 1;
  }
  if (!result.applied) return result;  // rolled back: nothing was written
  if (event) result.event_id = impl_->insert_event(*event);
  tx.commit();
  return result;
}

std::int64_t Store::commit_sample(const SampleRecord& x, std::int64_t next_cursor, const EventRecord* event) {
  std::lock_guard lock(impl_->write_mutex);
  Connection& w = impl_->writer;
  Transaction tx(w);
  {
    // Only a running run takes a sample: one that was aborted or paused meanwhile gets none.
    Statement c(w, std::string("UPDATE runs SET cursor = ?, sample_count = sample_count + 1, updated_at = ") + kNow +
                       " WHERE id = ? AND state = 'running'");
    c.bind(1, next_cursor).bind(2, x.run_id);
    c.step("advance run cursor");
    if (sqlite3_changes(w.db) != 1)
      throw RunNotRunning(x.run_id, x.point_index, impl_->state_in_transaction(x.run_id, "store a sample of"));
  }
  {
    Statement s(w,
                "INSERT INTO samples (run_id, point_idx, rig_time, raw_signal, raw_std, "
                "repeats, range, gain, dark_id, reference_id, bsdf, bsdf_sigma, "
                "cos_corrected, readback_json, retries, position_error, flags) "
                "VALUES (?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?,?)");
    s.bind(1, x.run_id).bind(2, x.point_index).bind(3, x.rig_time).bind(4, x.raw_signal);
    s.bind(5, x.raw_std).bind(6, x.repeats).bind(7, x.range).bind(8, x.gain).bind(9, x.dark_id);
    s.bind(10, x.reference_id).bind(11, x.bsdf).bind(12, x.bsdf_sigma).bind(13, x.cos_corrected);
    s.bind(14, x.readback_json).bind(15, x.retries).bind(16, x.position_error);
    s.bind(17, static_cast<std::int64_t>(x.flags));
    s.step("store sample");
  }
  const std::int64_t event_id = event ? impl_->insert_event(*event) : 0;
  tx.commit();
  return event_id;
}

void Store::visit_samples(std::int64_t run_id, std::int64_t after_point, std::size_t limit,
                          const std::function<void(const SampleRecord&)>& visit) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kSamplesPage);
  s.bind(1, run_id).bind(2, after_point).bind_limit(3, limit);
  while (s.step("list samples")) visit(read_sample(s));
}

std::vector<SampleRecord> Store::samples(std::int64_t run_id, std::int64_t after_point, std::size_t limit) const {
  std::vector<SampleRecord> out;
  visit_samples(run_id, after_point, limit, [&](const SampleRecord& x) { out.push_back(x); });
  return out;
}

std::vector<SampleRecord> Store::samples(std::int64_t run_id) const {
  return samples(run_id, -1, std::numeric_limits<std::size_t>::max());
}

std::int64_t Store::add_reference(const ReferenceRecord& r) {
  std::lock_guard lock(impl_->write_mutex);
  Statement s(impl_->writer,
              "INSERT INTO readings (run_id, kind, rig_time, signal, signal_std, range, gain, repeats, "
              "relative_sigma) VALUES (?,?,?,?,?,?,?,?,?)");
  s.bind(1, r.run_id).bind(2, r.kind).bind(3, r.rig_time).bind(4, r.signal).bind(5, r.signal_std);
  s.bind(6, r.range).bind(7, r.gain).bind(8, r.repeats).bind(9, r.relative_sigma);
  s.step(r.kind == "dark" ? "store dark reading" : "store reference reading");
  return sqlite3_last_insert_rowid(impl_->writer.db);
}

std::vector<ReferenceRecord> Store::references(std::int64_t run_id) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kReadings);
  s.bind(1, run_id);
  std::vector<ReferenceRecord> out;
  while (s.step("list readings")) {
    ReferenceRecord r;
    r.id = s.i64(0);
    r.run_id = s.i64(1);
    r.kind = s.text(2);
    r.rig_time = s.real(3);
    r.signal = s.real(4);
    r.signal_std = s.real(5);
    r.range = static_cast<int>(s.i64(6));
    r.gain = s.real(7);
    r.taken_at = s.text(8);
    r.repeats = static_cast<int>(s.i64(9));
    r.relative_sigma = s.real(10);
    out.push_back(std::move(r));
  }
  return out;
}

std::int64_t Store::append_event(const EventRecord& e) {
  std::lock_guard lock(impl_->write_mutex);
  return impl_->insert_event(e);
}

std::vector<EventRecord> Store::events(std::int64_t run_id, std::int64_t after_id, const std::string& kind) const {
  if (kind.empty()) return events(run_id, after_id, std::numeric_limits<std::size_t>::max());
  auto c = impl_->readers.lease();
  Statement s(*c, kEventsOfKind);
  s.bind(1, run_id).bind(2, kind).bind(3, after_id);
  std::vector<EventRecord> out;
  while (s.step("list events")) out.push_back(read_event(s));
  return out;
}

std::vector<EventRecord> Store::events(std::int64_t run_id, std::int64_t after_id, std::size_t limit) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kEventsPage);
  s.bind(1, run_id).bind(2, after_id).bind_limit(3, limit);
  std::vector<EventRecord> out;
  while (s.step("list events")) out.push_back(read_event(s));
  return out;
}

std::vector<EventRecord> Store::events_after(std::int64_t after_id, std::size_t limit) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kEventsAfter);
  s.bind(1, after_id).bind_limit(2, limit);
  std::vector<EventRecord> out;
  while (s.step("list events")) out.push_back(read_event(s));
  return out;
}

std::int64_t Store::last_event_id() const {
  auto c = impl_->readers.lease();
  Statement s(*c, "SELECT COALESCE(MAX(id), 0) FROM events");
  s.step("read the last event id");
  return s.i64(0);
}

std::int64_t Store::add_fit(const FitRecord& f) {
  std::lock_guard lock(impl_->write_mutex);
  Statement s(impl_->writer, "INSERT INTO fits (run_id, settings_json, result_json) VALUES (?,?,?)");
  s.bind(1, f.run_id).bind(2, f.settings_json).bind(3, f.result_json);
  s.step("store fit");
  return sqlite3_last_insert_rowid(impl_->writer.db);
}

std::vector<FitRecord> Store::fits(std::int64_t run_id) const {
  auto c = impl_->readers.lease();
  Statement s(*c, kFits);
  s.bind(1, run_id);
  std::vector<FitRecord> out;
  while (s.step("list fits")) {
    FitRecord f;
    f.id = s.i64(0);
    f.run_id = s.i64(1);
    f.created_at = s.text(2);
    f.settings_json = s.text(3);
    f.result_json = s.text(4);
    out.push_back(std::move(f));
  }
  return out;
}

std::vector<QueryPlan> Store::query_plans() const {
  const std::string scheduler = runs_in_states_sql(4);  // the engine's: every state a run can leave
  const std::vector<std::pair<const char*, std::string>> queries = {
      {"run", kRunById},
      {"runs page", kRunsPage},
      {"runs in states", scheduler},
      {"run state", kRunState},
      {"planned points", kPlannedPoints},
      {"planned points range", kPlannedRange},
      {"samples page", kSamplesPage},
      {"readings", kReadings},
      {"events page", kEventsPage},
      {"events of a kind", kEventsOfKind},
      {"events after", kEventsAfter},
      {"fits", kFits},
  };
  auto c = impl_->readers.lease();
  std::vector<QueryPlan> out;
  for (const auto& [name, sql] : queries) {
    Statement s(*c, "EXPLAIN QUERY PLAN " + sql);
    QueryPlan q{name, sql, ""};
    while (s.step("explain query plan")) q.plan += (q.plan.empty() ? "" : "\n") + s.text(3);
    out.push_back(std::move(q));
  }
  return out;
}

ReaderStats Store::reader_stats() const { return impl_->readers.stats(); }

std::string utc_timestamp() {
  const auto now = std::chrono::system_clock::now();
  const std::time_t seconds = std::chrono::system_clock::to_time_t(now);
  const auto millis = std::chrono::duration_cast<std::chrono::milliseconds>(now.time_since_epoch()).count() % 1000;
  std::tm tm{};
  gmtime_r(&seconds, &tm);
  char text[40];
  const size_t n = std::strftime(text, sizeof text, "%Y-%m-%dT%H:%M:%S", &tm);
  std::snprintf(text + n, sizeof text - n, ".%03dZ", static_cast<int>(millis));
  return text;
}

}  // namespace gonio::daemon
