#include "gonio/daemon/database_lock.hpp"

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <filesystem>
#include <system_error>

#include "gonio/daemon/store.hpp"  // utc_timestamp

namespace gonio::daemon {
namespace {

std::string lock_path_of(const std::string& db_path) {
  std::error_code error;
  // weakly_canonical resolves what exists (the folder, a link to the database), so "runs.db",
  // "./runs.db" and a symbolic link to it name one lock; a database not created yet still has one.
  const std::filesystem::path resolved = std::filesystem::weakly_canonical(std::filesystem::absolute(db_path), error);
  return (error ? db_path : resolved.string()) + "-lock";
}

std::string read_all(int fd) {
  std::string text;
  char buffer[256];
  for (off_t at = 0;;) {
    const ssize_t n = ::pread(fd, buffer, sizeof buffer, at);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) break;
    text.append(buffer, static_cast<std::size_t>(n));
    at += n;
    if (text.size() > 4096) break;  // a holder line is short; anything longer is not ours
  }
  while (!text.empty() && (text.back() == '\n' || text.back() == '\r' || text.back() == ' ')) text.pop_back();
  return text;
}

}  // namespace

DatabaseLock::DatabaseLock(const std::string& db_path) : path_(lock_path_of(db_path)) {
  fd_ = ::open(path_.c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
  if (fd_ < 0)
    throw std::runtime_error("cannot create the lock file " + path_ + " beside the database: " + std::strerror(errno) +
                             " (check that goniod's user may write to that folder)");
  int rc;
  while ((rc = ::flock(fd_, LOCK_EX | LOCK_NB)) != 0 && errno == EINTR) {
  }
  if (rc != 0) {
    const int error = errno;
    const std::string holder = error == EWOULDBLOCK ? read_all(fd_) : std::string();
    ::close(fd_);
    fd_ = -1;
    if (error != EWOULDBLOCK)
      throw std::runtime_error("cannot lock " + path_ + ": " + std::strerror(error));
    throw DatabaseLocked("the database " + db_path + " is in use by another goniod (" +
                             (holder.empty() ? std::string("it has not written its pid yet") : holder) +
                             "; lock file " + path_ + "): stop that goniod first, or start this one with another --db",
                         holder);
  }
  char host[256] = {};
  if (::gethostname(host, sizeof host - 1) != 0) std::strcpy(host, "unknown");
  const std::string line =
      "pid " + std::to_string(::getpid()) + " on host " + host + " since " + utc_timestamp() + "\n";
  // Best effort: the lock is the flock, the line only says who holds it.
  if (::ftruncate(fd_, 0) == 0) {
    std::size_t done = 0;
    while (done < line.size()) {
      const ssize_t n = ::pwrite(fd_, line.data() + done, line.size() - done, static_cast<off_t>(done));
      if (n < 0 && errno == EINTR) continue;
      if (n <= 0) break;
      done += static_cast<std::size_t>(n);
    }
  }
}

DatabaseLock::~DatabaseLock() {
  if (fd_ >= 0) ::close(fd_);  // closing the last descriptor releases the flock
}

}  // namespace gonio::daemon
