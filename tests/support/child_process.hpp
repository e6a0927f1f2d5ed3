// A long-running child process for tests: posix_spawn with stdout on a pipe (read line by line,
// waiting with poll, never a sleep) and stderr appended to a file; stopped by its own pid only.
#pragma once

#include <sys/types.h>

#include <optional>
#include <string>
#include <vector>

namespace gonio::test {

class ChildProcess {
 public:
  // argv[0] is a path. stderr_path empty: stderr is inherited. Throws std::runtime_error.
  explicit ChildProcess(std::vector<std::string> argv, const std::string& stderr_path = "");
  ~ChildProcess();  // terminate()
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;

  // The next stdout line starting with `prefix` (earlier lines are dropped), or nullopt after
  // `timeout_ms` or at EOF (the child closed stdout, usually because it exited).
  std::optional<std::string> wait_for_line(const std::string& prefix, int timeout_ms);
  // Every stdout line still unread until EOF or `timeout_ms`.
  std::vector<std::string> read_lines(int timeout_ms);

  bool running();                  // not yet exited (reaps it if it has)
  int terminate(int grace_ms = 5000);  // SIGTERM, SIGKILL after grace_ms; waitpid status; idempotent
  int kill();                      // SIGKILL and reap; waitpid status; idempotent
  int wait(int timeout_ms);        // waitpid status, or -1 if still running after timeout_ms
  pid_t pid() const { return pid_; }
  // After exit: the exit code, or -1 if a signal ended it.
  int exit_code() const;

 private:
  bool fill(int timeout_ms);  // reads what is available into buffer_; false at EOF or timeout
  pid_t pid_ = -1;
  int stdout_fd_ = -1;
  int pidfd_ = -1;  // pidfd_open: poll for the exit instead of sleeping
  std::string buffer_;
  int status_ = 0;
  bool exited_ = false;
};

}  // namespace gonio::test
