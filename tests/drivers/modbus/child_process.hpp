// A child process for tests: posix_spawn with stdout on a pipe, wait for a ready line (poll on
// the pipe, never a sleep), stopped by its pid (SIGTERM, then SIGKILL) and reaped.
#pragma once

#include <sys/types.h>

#include <optional>
#include <string>
#include <vector>

namespace gonio::test {

class ChildProcess {
 public:
  explicit ChildProcess(std::vector<std::string> argv);  // throws std::runtime_error
  ~ChildProcess();  // stop()
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  // The first stdout line starting with `prefix`, or nullopt after `timeout_ms` or at EOF.
  std::optional<std::string> wait_for_line(const std::string& prefix, int timeout_ms);
  // All of stdout until the child closes it (or `timeout_ms` passes), then its exit status.
  std::string read_all(int timeout_ms);
  int wait();  // blocks until the child exits; status as from waitpid
  int stop();  // SIGTERM (SIGKILL if it lingers), exit status as from waitpid; idempotent
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_ = -1;
  int stdout_fd_ = -1;
  std::string buffer_;
  int status_ = 0;
};

}  // namespace gonio::test
