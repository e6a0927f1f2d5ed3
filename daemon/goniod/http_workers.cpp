#include "http_workers.hpp"

#include <algorithm>

namespace gonio::goniod {

ElasticTaskQueue::ElasticTaskQueue(Options options) : options_(options) {
  options_.core = std::max<std::size_t>(1, options_.core);
  options_.max = std::max(options_.max, options_.core);
}

ElasticTaskQueue::~ElasticTaskQueue() { shutdown(); }

void ElasticTaskQueue::enqueue(std::function<void()> fn) {
  std::vector<std::thread> done;
  {
    std::lock_guard lock(mutex_);
    // Join threads that ended on their own (idle beyond the core), outside the lock.
    for (const auto id : finished_) {
      auto it = std::find_if(threads_.begin(), threads_.end(), [&](const std::thread& t) { return t.get_id() == id; });
      if (it != threads_.end()) {
        done.push_back(std::move(*it));
        threads_.erase(it);
      }
    }
    finished_.clear();
    jobs_.push_back(std::move(fn));
    // Every job that is not matched by an idle thread gets a new one: no connection waits for
    // another to finish (below the cap).
    if (idle_ < jobs_.size() && live_ < options_.max) {
      ++live_;
      peak_ = std::max(peak_, live_);
      threads_.emplace_back([this] { worker(); });
    }
  }
  work_.notify_one();
  for (auto& t : done) t.join();
}

void ElasticTaskQueue::worker() {
  std::unique_lock lock(mutex_);
  for (;;) {
    ++idle_;
    const bool woke = work_.wait_for(lock, options_.idle_exit, [&] { return stopping_ || !jobs_.empty(); });
    --idle_;
    if (!woke && live_ > options_.core) {
      --live_;
      finished_.push_back(std::this_thread::get_id());
      return;
    }
    if (jobs_.empty()) {
      if (stopping_) {
        --live_;
        return;
      }
      continue;
    }
    auto job = std::move(jobs_.front());
    jobs_.pop_front();
    lock.unlock();
    job();
    lock.lock();
  }
}

void ElasticTaskQueue::shutdown() {
  std::vector<std::thread> all;
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
    all.swap(threads_);
    finished_.clear();
  }
  work_.notify_all();
  for (auto& t : all)
    if (t.joinable()) t.join();
}

ElasticTaskQueue::Counts ElasticTaskQueue::counts() const {
  std::lock_guard lock(mutex_);
  return Counts{live_, idle_, jobs_.size(), peak_};
}

}  // namespace gonio::goniod
