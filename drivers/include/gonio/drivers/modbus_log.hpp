// Rate-limited logging through an injected sink: drivers link no logging library. Repeats of one
// key inside a window are counted, not printed; the next message of that key after the window
// carries the count: "... (12 more in 10 s)".
#pragma once

#include <chrono>
#include <cstdint>
#include <functional>
#include <map>
#include <mutex>
#include <string>

namespace gonio::drivers {

enum class LogLevel { debug, info, warning, error };
const char* to_string(LogLevel level);

using LogSink = std::function<void(LogLevel, const std::string&)>;

class RateLimitedLog {
 public:
  using Clock = std::function<std::chrono::steady_clock::time_point()>;

  // A null sink drops everything. `clock` defaults to steady_clock::now (inject one in tests).
  explicit RateLimitedLog(LogSink sink, std::chrono::milliseconds window = std::chrono::seconds(10),
                          Clock clock = {});
  ~RateLimitedLog();  // emits the pending counts
  RateLimitedLog(const RateLimitedLog&) = delete;
  RateLimitedLog& operator=(const RateLimitedLog&) = delete;

  // Emits `message` unless `key` was already emitted inside the current window.
  void log(LogLevel level, const std::string& key, const std::string& message);
  // Emits "<last message> (N more in W s)" for every key with suppressed repeats.
  void flush();

  std::uint64_t suppressed_total() const;

 private:
  struct Entry {
    std::chrono::steady_clock::time_point window_start;
    std::uint64_t suppressed = 0;
    LogLevel level = LogLevel::info;
    std::string last_message;
  };
  std::string suffix(const Entry& entry) const;

  LogSink sink_;
  std::chrono::milliseconds window_;
  Clock clock_;
  mutable std::mutex mutex_;
  std::map<std::string, Entry> entries_;
  std::uint64_t suppressed_total_ = 0;
};

}  // namespace gonio::drivers
