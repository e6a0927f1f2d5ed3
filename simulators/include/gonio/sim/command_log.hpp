// Log of every commanded axis target (axis, value, rig time), one CSV line each, flushed per line
// so a test can read it while the simulator runs or after it was killed.
#pragma once

#include <cstdio>
#include <mutex>
#include <string>

namespace gonio::sim {

class CommandLog {
 public:
  CommandLog() = default;  // no file: logs nothing
  explicit CommandLog(const std::string& path);
  ~CommandLog();
  CommandLog(const CommandLog&) = delete;
  CommandLog& operator=(const CommandLog&) = delete;

  // Header line: "rig_time,axis,unit,target_deg,kind" (kind: move, home, stop).
  void record(double rig_time, const std::string& axis, int unit, double target_deg,
              const char* kind);

 private:
  std::FILE* file_ = nullptr;
  std::mutex mutex_;
};

}  // namespace gonio::sim
