#include <vector>

#include "gonio/drivers/modbus_log.hpp"

namespace gonio::drivers {

const char* to_string(LogLevel level) {
  switch (level) {
    case LogLevel::debug: return "debug";
    case LogLevel::info: return "info";
    case LogLevel::warning: return "warning";
    case LogLevel::error: return "error";
  }
  return "unknown";
}

RateLimitedLog::RateLimitedLog(LogSink sink, std::chrono::milliseconds window, Clock clock)
    : sink_(std::move(sink)), window_(window), clock_(std::move(clock)) {
  if (!clock_) clock_ = [] { return std::chrono::steady_clock::now(); };
}

RateLimitedLog::~RateLimitedLog() { flush(); }

std::string RateLimitedLog::suffix(const Entry& entry) const {
  const auto ms = window_.count();
  const std::string span = ms % 1000 == 0 ? std::to_string(ms / 1000) + " s"
                                          : std::to_string(ms) + " ms";
  return " (" + std::to_string(entry.suppressed) + " more in " + span + ")";
}

void RateLimitedLog::log(LogLevel level, const std::string& key, const std::string& message) {
  std::vector<std::pair<LogLevel, std::string>> out;
  {
    std::lock_guard lock(mutex_);
    const auto now = clock_();
    auto it = entries_.find(key);
    if (it != entries_.end() && now - it->second.window_start < window_) {
      ++it->second.suppressed;
      ++suppressed_total_;
      it->second.last_message = message;
      it->second.level = level;
      return;
    }
    if (it == entries_.end()) {
      out.emplace_back(level, message);
      entries_.emplace(key, Entry{now, 0, level, message});
    } else {
      Entry& e = it->second;
      // The window is over: the new message carries the count of the one before.
      out.emplace_back(level, e.suppressed > 0 ? message + suffix(e) : message);
      e = Entry{now, 0, level, message};
    }
  }
  // The sink runs outside the lock: it may be slow or log itself.
  if (sink_) for (auto& [l, m] : out) sink_(l, m);
}

void RateLimitedLog::flush() {
  std::vector<std::pair<LogLevel, std::string>> out;
  {
    std::lock_guard lock(mutex_);
    for (auto& [key, e] : entries_) {
      if (e.suppressed > 0) {
        out.emplace_back(e.level, e.last_message + suffix(e));
        e.suppressed = 0;
      }
    }
  }
  if (sink_) for (auto& [l, m] : out) sink_(l, m);
}

std::uint64_t RateLimitedLog::suppressed_total() const {
  std::lock_guard lock(mutex_);
  return suppressed_total_;
}

}  // namespace gonio::drivers
