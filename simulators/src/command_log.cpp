#include "gonio/sim/command_log.hpp"

#include <stdexcept>

namespace gonio::sim {

CommandLog::CommandLog(const std::string& path) {
  if (path.empty()) return;
  file_ = std::fopen(path.c_str(), "w");
  if (!file_) throw std::runtime_error("cannot open command log " + path);
  std::fputs("rig_time,axis,unit,target_deg,kind\n", file_);
  std::fflush(file_);
}

CommandLog::~CommandLog() {
  if (file_) std::fclose(file_);
}

void CommandLog::record(double rig_time, const std::string& axis, int unit, double target_deg,
                        const char* kind) {
  if (!file_) return;
  std::lock_guard lock(mutex_);
  std::fprintf(file_, "%.6f,%s,%d,%.17g,%s\n", rig_time, axis.c_str(), unit, target_deg, kind);
  std::fflush(file_);  // a killed simulator still leaves every line before the kill
}

}  // namespace gonio::sim
