// One goniod per database: an exclusive flock(2) on "<db>-lock" beside the database, holding the
// pid, host and start time of its holder. The kernel drops the lock when the process ends, kill -9
// included, so no stale lock outlives its goniod (the file stays and is reused). goniod takes it
// before it opens the store; a Store alone does not (tests and tools inspect a live database).
#pragma once

#include <stdexcept>
#include <string>

namespace gonio::daemon {

// The lock is held by another process: who, since when, and what to do.
class DatabaseLocked : public std::runtime_error {
 public:
  DatabaseLocked(const std::string& message, std::string holder) : std::runtime_error(message), holder_(std::move(holder)) {}
  // The holder's line as it wrote it ("pid 1234 on host lab-pc since 2026-12-18T14:02:33.101Z"),
  // empty when it had not written it yet.
  const std::string& holder() const { return holder_; }

 private:
  std::string holder_;
};

class DatabaseLock {
 public:
  // Takes the lock for `db_path` (relative paths and symbolic links resolved, so two spellings of
  // one database meet at one lock). Throws DatabaseLocked when another process holds it, and
  // std::runtime_error naming the file when the lock file cannot be created.
  explicit DatabaseLock(const std::string& db_path);
  ~DatabaseLock();  // releases the lock (the file stays)
  DatabaseLock(const DatabaseLock&) = delete;
  DatabaseLock& operator=(const DatabaseLock&) = delete;

  const std::string& path() const { return path_; }  // the lock file

 private:
  int fd_ = -1;
  std::string path_;
};

}  // namespace gonio::daemon
