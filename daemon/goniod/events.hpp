// goniod's event sequence (docs/api.md, "Events"). One rule: an event's id is assigned by the
// store and the event is published under one lock, so subscribers see ids in increasing order and
// never miss an event with a lower id than one they have seen. The live buffer is bounded; a
// subscriber that asks for older events, or falls behind it, gets them from the store.
#pragma once

#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include "gonio/daemon/store.hpp"
#include "gonio/protocol/messages.hpp"

namespace gonio::goniod {

protocol::EventMessage to_message(const daemon::EventRecord& e);

// Fan-out of published events to the live streams. Entries carry the hub's own sequence number;
// an event the store could not take (disk full) has id 0 and still takes its place in the
// sequence, so a live subscriber sees it.
class EventHub {
 public:
  explicit EventHub(std::size_t capacity = 4096);

  struct Entry {
    std::uint64_t seq = 0;
    protocol::EventMessage event;  // event.id == 0: not stored
  };

  // Where a subscriber that has seen every stored event up to `after_id` starts in the buffer:
  // the sequence number to wait after, or nullopt when events with ids in (after_id, oldest in
  // the buffer) may have left it (or never entered it: before goniod started) and must be read
  // from the store first.
  std::optional<std::uint64_t> locate(std::int64_t after_id) const;

  struct Batch {
    std::vector<Entry> entries;
    bool overrun = false;  // entries after `after_seq` have left the buffer: read the store
    bool closed = false;
  };
  // The entries after sequence number `after_seq`, waiting up to `wait_ms` for one.
  Batch wait_after(std::uint64_t after_seq, int wait_ms) const;

  void close();

  // For EventLog only (under its sequence lock).
  void publish(const protocol::EventMessage& event);
  void set_stored_through(std::int64_t id);  // events up to this id are in the store, not here

 private:
  std::size_t capacity_;
  mutable std::mutex mutex_;
  mutable std::condition_variable changed_;
  std::deque<Entry> entries_;
  std::uint64_t next_seq_ = 1;
  std::int64_t dropped_through_ = 0;  // the largest stored id that left the buffer (or predates it)
  bool closed_ = false;
};

// The one way an event is made: every append to the store's event log and every store write that
// carries an event (a state transition, a committed sample) goes through here.
class EventLog {
 public:
  using Observer = std::function<void(const daemon::EventRecord&)>;
  // `observer` sees every published event, in order, under the sequence lock: it must return at
  // once (the log line; the fitter queueing a plan's fit).
  EventLog(daemon::Store& store, EventHub& hub, Observer observer = {});

  // Appends and publishes. Never throws: an event the store cannot take is published with id 0
  // and data.stored = false and data.store_error naming the failure, so live subscribers still see
  // it; the returned record says what happened.
  daemon::EventRecord append(std::int64_t run_id, const std::string& kind, const std::string& message,
                             const std::string& data_json = "{}");

  // Runs `write(&event)`, a store write that appends `event` in its own transaction and returns
  // the event's id (0: it wrote no event, e.g. a refused transition), and publishes the event when
  // it was written. An exception from `write` propagates and nothing is published.
  std::int64_t write_with(daemon::EventRecord& event,
                          const std::function<std::int64_t(const daemon::EventRecord*)>& write);

  static daemon::EventRecord make(std::int64_t run_id, const std::string& kind, const std::string& message,
                                  const std::string& data_json = "{}");

 private:
  void publish_locked(const daemon::EventRecord& event);

  daemon::Store& store_;
  EventHub& hub_;
  Observer observer_;
  std::mutex sequence_;
};

}  // namespace gonio::goniod
