// The HTTP server's threads. cpp-httplib serves each connection on one task of its TaskQueue
// from accept to close, keep-alive waits and live event streams included; its own ThreadPool has
// a fixed count (8 here), so eight open streams left an emergency stop waiting for a thread. This
// queue gives every connection a thread at once: idle threads are reused, and a new one is made
// when none is idle, up to a cap far above what the live-stream and long-request limits let
// clients hold (docs/api.md, "Limits"). Threads beyond the core count end after an idle spell.
#pragma once

#include <condition_variable>
#include <cstddef>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

#include <httplib.h>

namespace gonio::goniod {

class ElasticTaskQueue final : public httplib::TaskQueue {
 public:
  struct Options {
    std::size_t core = 4;       // threads kept when idle
    std::size_t max = 256;      // beyond this a connection waits for a thread to come free
    std::chrono::milliseconds idle_exit{10000};  // a thread above `core` idle this long ends
  };
  explicit ElasticTaskQueue(Options options);
  ElasticTaskQueue() : ElasticTaskQueue(Options{}) {}
  ~ElasticTaskQueue() override;

  void enqueue(std::function<void()> fn) override;
  void shutdown() override;  // runs what is queued, then joins every thread

  struct Counts {
    std::size_t threads = 0, idle = 0, queued = 0, peak_threads = 0;
  };
  Counts counts() const;

 private:
  void worker();

  Options options_;
  mutable std::mutex mutex_;
  std::condition_variable work_;
  std::deque<std::function<void()>> jobs_;
  std::vector<std::thread> threads_;
  std::size_t idle_ = 0, live_ = 0, peak_ = 0;
  std::vector<std::thread::id> finished_;  // threads that ended on their own, to join
  bool stopping_ = false;
};

}  // namespace gonio::goniod
