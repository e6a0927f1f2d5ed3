#include "gonio/daemon/store.hpp"

#include <cstdio>
#include <ctime>
#include <chrono>
#include <sqlite3.h>

#include <algorithm>
#include <array>
#include <mutex>
#include <string_view>

namespace gonio::daemon {

StoreError::StoreError(const std::string& what, int sqlite_code, std::string sqlite_text)
    : std::runtime_error(what + ": " + sqlite_text + " (SQLite code " + std::to_string(sqlite_code) +
                         ")"),
      code_(sqlite_code),
      text_(std::move(sqlite_text)) {}

bool StoreError::retryable() const {
  const int primary = code_ & 0xff;
  return primary == SQLITE_FULL || primary == SQLITE_IOERR || primary == SQLITE_BUSY ||
         primary == SQLITE_LOCKED;
}

bool StoreError::duplicate() const {
  return code_ == SQLITE_CONSTRAINT_PRIMARYKEY || code_ == SQLITE_CONSTRAINT_UNIQUE;
}

namespace {

constexpr std::array<const char*, 7> kStateNames = {"queued",    "running",   "paused", "suspended",
                                                     "completed", "aborted", "failed"};

// Schema migrations, applied in order; user_version counts how many have run.
constexpr std::array<const char*, 2> kMigrations = {R"sql(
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
)sql"};

}  // namespace

struct Store::Impl {
  sqlite3* db = nullptr;
  // Closed here, so a constructor that throws (a database from a newer goniod) closes it too.
  ~Impl() {
    if (db) sqlite3_close_v2(db);
  }
  // One connection shared by the engine and the API threads: a transaction must not interleave
  // with another thread's statements, so every public method holds this.
  mutable std::mutex mutex;

  [[noreturn]] void fail(const std::string& what, int code) const {
    throw StoreError(what, sqlite3_extended_errcode(db) ? sqlite3_extended_errcode(db) : code,
                     sqlite3_errmsg(db));
  }

  void exec(const char* sql, const char* what) {
    char* message = nullptr;
    const int rc = sqlite3_exec(db, sql, nullptr, nullptr, &message);
    if (rc != SQLITE_OK) {
      std::string text = message ? message : sqlite3_errstr(rc);
      sqlite3_free(message);
      throw StoreError(what, sqlite3_extended_errcode(db), text);
    }
  }

  // A prepared statement with positional binds; finalized on scope exit.
  class Statement {
   public:
    Statement(const Impl& impl, std::string_view sql) : impl_(impl) {
      const int rc = sqlite3_prepare_v2(impl.db, sql.data(), static_cast<int>(sql.size()), &stmt_,
                                        nullptr);
      if (rc != SQLITE_OK) impl.fail("prepare " + std::string(sql.substr(0, 40)), rc);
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
    // True while there is a row; throws on error.
    bool step(const char* what) {
      const int rc = sqlite3_step(stmt_);
      if (rc == SQLITE_ROW) return true;
      if (rc == SQLITE_DONE) return false;
      impl_.fail(what, rc);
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
      if (rc != SQLITE_OK) impl_.fail("bind", rc);
      return *this;
    }
    const Impl& impl_;
    sqlite3_stmt* stmt_ = nullptr;
  };

  // BEGIN IMMEDIATE ... COMMIT, rolled back if the scope is left by an exception.
  class Transaction {
   public:
    explicit Transaction(Impl& impl) : impl_(impl) { impl_.exec("BEGIN IMMEDIATE", "begin"); }
    ~Transaction() {
      if (!done_) sqlite3_exec(impl_.db, "ROLLBACK", nullptr, nullptr, nullptr);
    }
    void commit() {
      impl_.exec("COMMIT", "commit");
      done_ = true;
    }

   private:
    Impl& impl_;
    bool done_ = false;
  };

  // The one INSERT into the append-only log; callers hold the mutex (and maybe a transaction).
  std::int64_t insert_event(const EventRecord& e) {
    Statement s(*this, "INSERT INTO events (run_id, kind, message, data_json) VALUES (?,?,?,?)");
    s.bind(1, e.run_id).bind(2, e.kind).bind(3, e.message);
    s.bind(4, e.data_json.empty() ? std::string("{}") : e.data_json);
    s.step("append event");
    return sqlite3_last_insert_rowid(db);
  }

  int user_version() const {
    Statement s(*this, "PRAGMA user_version");
    s.step("read schema version");
    return static_cast<int>(s.i64(0));
  }
};

const char* to_string(RunState state) { return kStateNames[static_cast<size_t>(state)]; }

const std::vector<TransitionRule>& transition_table() {
  using S = RunState;
  using T = RunTransition;
  static const std::vector<TransitionRule> table = {
      {T::start, {S::queued}, S::running, "the scheduler takes a queued run"},
      {T::pause, {S::queued, S::running}, S::paused, "the operator (or the emergency stop) pauses it"},
      {T::resume, {S::paused, S::suspended}, S::running, "the operator resumes it"},
      {T::suspend, {S::running}, S::suspended, "a device or store fault"},
      {T::complete, {S::running}, S::completed, "every point stored"},
      {T::abort, {S::queued, S::running, S::paused, S::suspended}, S::aborted, "the operator aborts it"},
      {T::fail, {S::queued, S::running, S::paused, S::suspended}, S::failed, "the stored plan no longer parses"},
  };
  return table;
}
const TransitionRule& rule_of(RunTransition t) { return transition_table()[static_cast<size_t>(t)]; }
const char* to_string(RunTransition t) {
  static const char* names[] = {"start", "pause", "resume", "suspend", "complete", "abort", "fail"};
  return names[static_cast<size_t>(t)];
}

std::optional<RunState> run_state_from_string(const std::string& name) {
  for (size_t k = 0; k < kStateNames.size(); ++k)
    if (name == kStateNames[k]) return static_cast<RunState>(k);
  return std::nullopt;
}

bool is_terminal(RunState state) {
  return state == RunState::completed || state == RunState::aborted || state == RunState::failed;
}

Store::Store(const std::string& path) : impl_(std::make_unique<Impl>()) {
  const int rc = sqlite3_open_v2(path.c_str(), &impl_->db,
                                 SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE | SQLITE_OPEN_FULLMUTEX,
                                 nullptr);
  if (rc != SQLITE_OK) {
    const std::string text = impl_->db ? sqlite3_errmsg(impl_->db) : sqlite3_errstr(rc);
    sqlite3_close(impl_->db);
    impl_->db = nullptr;
    throw StoreError("open database " + path + " (check the path and its permissions)", rc, text);
  }
  sqlite3_extended_result_codes(impl_->db, 1);
  sqlite3_busy_timeout(impl_->db, 5000);
  // WAL keeps readers off the writer's back; FULL syncs each commit so a stored sample survives
  // power loss, not only a killed process (about 6k commits/s here: far above a sweep's rate).
  impl_->exec("PRAGMA journal_mode=WAL", "set WAL mode");
  impl_->exec("PRAGMA synchronous=FULL", "set synchronous");
  impl_->exec("PRAGMA foreign_keys=ON", "enable foreign keys");

  const int version = impl_->user_version();
  if (version > static_cast<int>(kMigrations.size())) {
    throw StoreError("database " + path + " has schema version " + std::to_string(version) +
                         ", newer than this goniod knows (" + std::to_string(kMigrations.size()) +
                         "): upgrade goniod or use another --db",
                     SQLITE_MISMATCH, "schema too new");
  }
  for (size_t v = static_cast<size_t>(version); v < kMigrations.size(); ++v) {
    Impl::Transaction tx(*impl_);
    impl_->exec(kMigrations[v], "migrate schema");
    const std::string pragma = "PRAGMA user_version = " + std::to_string(v + 1);
    impl_->exec(pragma.c_str(), "record schema version");
    tx.commit();
  }
}

Store::~Store() = default;  // Impl closes the connection



int Store::schema_version() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->user_version();
}

std::int64_t Store::create_run(const NewRun& run) {
  std::lock_guard lock(impl_->mutex);
  Impl::Transaction tx(*impl_);
  {
    Impl::Statement s(*impl_,
                      "INSERT INTO runs (state, plan_name, plan_toml, rig_toml, sample_json, "
                      "software_version, estimated_rig_time) VALUES (?,?,?,?,?,?,?)");
    s.bind(1, std::string(to_string(RunState::queued)))
        .bind(2, run.plan_name)
        .bind(3, run.plan_toml)
        .bind(4, run.rig_toml)
        .bind(5, run.sample_json)
        .bind(6, run.software_version)
        .bind(7, run.estimated_rig_time);
    s.step("insert run");
  }
  const std::int64_t id = sqlite3_last_insert_rowid(impl_->db);
  Impl::Statement p(*impl_,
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

namespace {

constexpr const char* kRunColumns =
    "SELECT r.id, r.created_at, r.updated_at, r.state, r.reason, r.plan_name, r.plan_toml, "
    "r.rig_toml, r.sample_json, r.software_version, r.estimated_rig_time, r.cursor, "
    "(SELECT COUNT(*) FROM planned_points p WHERE p.run_id = r.id), "
    "(SELECT COUNT(*) FROM samples s WHERE s.run_id = r.id) FROM runs r";

template <class S>
RunRecord read_run(const S& s) {
  RunRecord r;
  r.id = s.i64(0);
  r.created_at = s.text(1);
  r.updated_at = s.text(2);
  r.state = run_state_from_string(s.text(3)).value_or(RunState::failed);
  r.reason = s.text(4);
  r.plan_name = s.text(5);
  r.plan_toml = s.text(6);
  r.rig_toml = s.text(7);
  r.sample_json = s.text(8);
  r.software_version = s.text(9);
  r.estimated_rig_time = s.real(10);
  r.cursor = s.i64(11);
  r.point_count = s.i64(12);
  r.sample_count = s.i64(13);
  return r;
}

}  // namespace

std::optional<RunRecord> Store::run(std::int64_t id) const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_, std::string(kRunColumns) + " WHERE r.id = ?");
  s.bind(1, id);
  if (!s.step("read run")) return std::nullopt;
  return read_run(s);
}

std::vector<RunRecord> Store::runs() const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_, std::string(kRunColumns) + " ORDER BY r.id");
  std::vector<RunRecord> out;
  while (s.step("list runs")) out.push_back(read_run(s));
  return out;
}

std::vector<PlannedPoint> Store::planned_points(std::int64_t run_id) const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_,
                    "SELECT idx, theta_i, theta_o, phi_o, lit_from, side, axes_json, masked, "
                    "mask_reason FROM planned_points WHERE run_id = ? ORDER BY idx");
  s.bind(1, run_id);
  std::vector<PlannedPoint> out;
  while (s.step("list planned points")) {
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
    out.push_back(std::move(p));
  }
  return out;
}

std::int64_t Store::set_state(std::int64_t run_id, RunState state, const std::string& reason,
                              const EventRecord* event) {
  std::lock_guard lock(impl_->mutex);
  Impl::Transaction tx(*impl_);
  {
    Impl::Statement s(*impl_,
                      "UPDATE runs SET state = ?, reason = ?, "
                      "updated_at = strftime('%Y-%m-%dT%H:%M:%fZ','now') WHERE id = ?");
    s.bind(1, std::string(to_string(state))).bind(2, reason).bind(3, run_id);
    s.step("set run state");
    if (sqlite3_changes(impl_->db) != 1)
      throw StoreError("set state of run " + std::to_string(run_id), SQLITE_NOTFOUND, "no such run");
  }
  const std::int64_t event_id = event ? impl_->insert_event(*event) : 0;
  tx.commit();
  return event_id;
}

TransitionResult Store::transition(std::int64_t run_id, RunTransition t, const std::string& reason,
                                   const EventRecord* event) {
  std::lock_guard lock(impl_->mutex);
  Impl::Transaction tx(*impl_);
  TransitionResult r;
  {
    Impl::Statement q(*impl_, "SELECT state FROM runs WHERE id = ?");
    q.bind(1, run_id);
    if (!q.step("read state")) throw StoreError("transition of run " + std::to_string(run_id), SQLITE_NOTFOUND, "no such run");
    r.found = run_state_from_string(q.text(0)).value_or(RunState::failed);
  }
  const auto& rule = rule_of(t);
  if (std::find(rule.from.begin(), rule.from.end(), r.found) == rule.from.end()) return r;
  {
    Impl::Statement s(*impl_, "UPDATE runs SET state = ?, reason = ?, updated_at = strftime('%Y-%m-%dT%H:%M:%fZ','now') WHERE id = ?");
    s.bind(1, std::string(to_string(rule.to))).bind(2, reason).bind(3, run_id);
    s.step("set run state");
  }
  r.applied = true;
  r.event_id = event ? impl_->insert_event(*event) : 0;
  tx.commit();
  return r;
}

std::vector<RunSummary> Store::runs_in_states(std::initializer_list<RunState> states) const {
  std::vector<RunSummary> out;
  for (auto& r : runs())
    if (std::find(states.begin(), states.end(), r.state) != states.end()) out.push_back(r);
  return out;
}

std::vector<EventRecord> Store::events_after(std::int64_t after_id, std::size_t limit) const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_, "SELECT id, run_id, at, kind, message, data_json FROM events WHERE id > ? ORDER BY id LIMIT ?");
  s.bind(1, after_id).bind(2, static_cast<std::int64_t>(limit));
  std::vector<EventRecord> out;
  while (s.step("list events")) {
    EventRecord e;
    e.id = s.i64(0); e.run_id = s.i64(1); e.at = s.text(2); e.kind = s.text(3); e.message = s.text(4); e.data_json = s.text(5);
    out.push_back(std::move(e));
  }
  return out;
}

std::int64_t Store::last_event_id() const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_, "SELECT COALESCE(MAX(id), 0) FROM events");
  s.step("last event id");
  return s.i64(0);
}

std::int64_t Store::commit_sample(const SampleRecord& x, std::int64_t next_cursor,
                                  const EventRecord* event) {
  std::lock_guard lock(impl_->mutex);
  Impl::Transaction tx(*impl_);
  {
    Impl::Statement s(*impl_,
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
  {
    Impl::Statement c(*impl_,
                      "UPDATE runs SET cursor = ?, "
                      "updated_at = strftime('%Y-%m-%dT%H:%M:%fZ','now') WHERE id = ? AND state = 'running'");
    c.bind(1, next_cursor).bind(2, x.run_id);
    c.step("advance run cursor");
    if (sqlite3_changes(impl_->db) != 1) throw RunNotRunning("run " + std::to_string(x.run_id) + " is no longer running", RunState::aborted);
  }
  const std::int64_t event_id = event ? impl_->insert_event(*event) : 0;
  tx.commit();
  return event_id;
}

std::vector<SampleRecord> Store::samples(std::int64_t run_id) const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_,
                    "SELECT run_id, point_idx, rig_time, raw_signal, raw_std, repeats, range, "
                    "gain, dark_id, reference_id, bsdf, bsdf_sigma, cos_corrected, readback_json, "
                    "retries, position_error, flags, taken_at FROM samples WHERE run_id = ? "
                    "ORDER BY point_idx");
  s.bind(1, run_id);
  std::vector<SampleRecord> out;
  while (s.step("list samples")) {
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
    out.push_back(std::move(x));
  }
  return out;
}

std::int64_t Store::add_reference(const ReferenceRecord& r) {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_,
                    "INSERT INTO readings (run_id, kind, rig_time, signal, signal_std, range, gain, repeats, "
                    "relative_sigma) VALUES (?,?,?,?,?,?,?,?,?)");
  s.bind(1, r.run_id).bind(2, r.kind).bind(3, r.rig_time).bind(4, r.signal).bind(5, r.signal_std);
  s.bind(6, r.range).bind(7, r.gain).bind(8, r.repeats).bind(9, r.relative_sigma);
  s.step(r.kind == "dark" ? "store dark reading" : "store reference reading");
  return sqlite3_last_insert_rowid(impl_->db);
}

std::vector<ReferenceRecord> Store::references(std::int64_t run_id) const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_,
                    "SELECT id, run_id, kind, rig_time, signal, signal_std, range, gain, taken_at, repeats, "
                    "relative_sigma "
                    "FROM readings WHERE run_id = ? ORDER BY id");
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
  std::lock_guard lock(impl_->mutex);
  return impl_->insert_event(e);
}

std::vector<EventRecord> Store::events(std::int64_t run_id, std::int64_t after_id,
                                      const std::string& kind) const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_,
                    "SELECT id, run_id, at, kind, message, data_json FROM events "
                    "WHERE run_id = ? AND id > ? AND (? = '' OR kind = ?) ORDER BY id");
  s.bind(1, run_id).bind(2, after_id).bind(3, kind).bind(4, kind);
  std::vector<EventRecord> out;
  while (s.step("list events")) {
    EventRecord e;
    e.id = s.i64(0);
    e.run_id = s.i64(1);
    e.at = s.text(2);
    e.kind = s.text(3);
    e.message = s.text(4);
    e.data_json = s.text(5);
    out.push_back(std::move(e));
  }
  return out;
}

std::int64_t Store::add_fit(const FitRecord& f) {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_, "INSERT INTO fits (run_id, settings_json, result_json) VALUES (?,?,?)");
  s.bind(1, f.run_id).bind(2, f.settings_json).bind(3, f.result_json);
  s.step("store fit");
  return sqlite3_last_insert_rowid(impl_->db);
}

std::vector<FitRecord> Store::fits(std::int64_t run_id) const {
  std::lock_guard lock(impl_->mutex);
  Impl::Statement s(*impl_,
                    "SELECT id, run_id, created_at, settings_json, result_json FROM fits "
                    "WHERE run_id = ? ORDER BY id");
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
