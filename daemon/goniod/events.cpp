#include "events.hpp"

#include <nlohmann/json.hpp>

namespace gonio::goniod {

using nlohmann::json;
namespace gp = gonio::protocol;

gp::EventMessage to_message(const daemon::EventRecord& e) {
  gp::EventMessage m;
  m.id = e.id;
  m.run_id = e.run_id;
  m.at = e.at;
  m.kind = e.kind;
  m.message = e.message;
  m.data = json::parse(e.data_json.empty() ? "{}" : e.data_json, nullptr, false);
  if (m.data.is_discarded()) m.data = json::object();
  return m;
}

EventHub::EventHub(std::size_t capacity) : capacity_(capacity < 16 ? 16 : capacity) {}

std::optional<std::uint64_t> EventHub::locate(std::int64_t after_id) const {
  std::lock_guard lock(mutex_);
  if (after_id < dropped_through_) return std::nullopt;  // some of what follows is only in the store
  // Start after the last stored entry the subscriber has seen; entries are in id order.
  std::uint64_t seq = entries_.empty() ? next_seq_ - 1 : entries_.front().seq - 1;
  for (const Entry& e : entries_) {
    if (e.event.id != 0 && e.event.id > after_id) break;
    if (e.event.id != 0) seq = e.seq;
  }
  return seq;
}

EventHub::Batch EventHub::wait_after(std::uint64_t after_seq, int wait_ms) const {
  std::unique_lock lock(mutex_);
  changed_.wait_for(lock, std::chrono::milliseconds(wait_ms),
                    [&] { return closed_ || next_seq_ - 1 > after_seq; });
  Batch out;
  out.closed = closed_;
  if (!entries_.empty() && entries_.front().seq > after_seq + 1) {
    out.overrun = true;
    return out;
  }
  for (const Entry& e : entries_)
    if (e.seq > after_seq) out.entries.push_back(e);
  return out;
}

void EventHub::close() {
  {
    std::lock_guard lock(mutex_);
    closed_ = true;
  }
  changed_.notify_all();
}

void EventHub::publish(const gp::EventMessage& event) {
  {
    std::lock_guard lock(mutex_);
    entries_.push_back(Entry{next_seq_++, event});
    while (entries_.size() > capacity_) {
      if (entries_.front().event.id > dropped_through_) dropped_through_ = entries_.front().event.id;
      entries_.pop_front();
    }
  }
  changed_.notify_all();
}

void EventHub::set_stored_through(std::int64_t id) {
  std::lock_guard lock(mutex_);
  if (id > dropped_through_) dropped_through_ = id;
}

EventLog::EventLog(daemon::Store& store, EventHub& hub, Observer observer)
    : store_(store), hub_(hub), observer_(std::move(observer)) {
  // What the store held before goniod started is read from the store, not the buffer.
  hub_.set_stored_through(store_.last_event_id());
}

daemon::EventRecord EventLog::make(std::int64_t run_id, const std::string& kind, const std::string& message,
                                   const std::string& data_json) {
  daemon::EventRecord e;
  e.run_id = run_id;
  e.kind = kind;
  e.message = message;
  e.data_json = data_json.empty() ? "{}" : data_json;
  e.at = daemon::utc_timestamp();  // the store stamps its own copy; the live stream needs one too
  return e;
}

void EventLog::publish_locked(const daemon::EventRecord& event) {
  hub_.publish(to_message(event));
  if (observer_) observer_(event);
}

daemon::EventRecord EventLog::append(std::int64_t run_id, const std::string& kind, const std::string& message,
                                     const std::string& data_json) {
  daemon::EventRecord e = make(run_id, kind, message, data_json);
  std::lock_guard lock(sequence_);
  try {
    e.id = store_.append_event(e);
  } catch (const std::exception& failure) {
    // A full disk must not hide the event from live subscribers: it goes out unstored, saying so.
    json data = json::parse(e.data_json, nullptr, false);
    if (!data.is_object()) data = json::object();
    data["stored"] = false;
    data["store_error"] = failure.what();
    e.data_json = data.dump();
    e.id = 0;
  }
  publish_locked(e);
  return e;
}

std::int64_t EventLog::write_with(daemon::EventRecord& event,
                                  const std::function<std::int64_t(const daemon::EventRecord*)>& write) {
  std::lock_guard lock(sequence_);
  const std::int64_t id = write(&event);
  if (id != 0) {
    event.id = id;
    publish_locked(event);
  }
  return id;
}

}  // namespace gonio::goniod
