// goniod's event sequence (daemon/goniod/events.hpp): ids are assigned and published in one order
// whatever thread appends, a subscriber that starts anywhere sees every later event exactly once
// (from the store while they are older than the live buffer), and an event the store cannot take
// still goes out, saying so.
#include <gtest/gtest.h>

#include <sqlite3.h>

#include <atomic>
#include <filesystem>
#include <set>
#include <thread>

#include "events.hpp"
#include "gonio/daemon/store.hpp"

namespace gonio::goniod {
namespace {

std::string temp_db(const std::string& name) {
  const auto path = std::filesystem::path(::testing::TempDir()) / (name + "-" + std::to_string(::getpid()) + ".db");
  std::filesystem::remove(path);
  std::filesystem::remove(path.string() + "-wal");
  std::filesystem::remove(path.string() + "-shm");
  return path.string();
}

// What a stream does (api.cpp's /v1/events): from the store while the buffer cannot serve
// `after`, then from the buffer; returns the ids it delivered, in order, until `until` is seen.
std::vector<std::int64_t> follow(const daemon::Store& store, const EventHub& hub, std::int64_t after,
                                 std::int64_t until) {
  std::vector<std::int64_t> seen;
  std::int64_t last = after;
  bool live = false;  // caught up: reading the buffer from `seq`
  std::uint64_t seq = 0;
  while (last < until) {
    if (!live) {
      if (const auto at = hub.locate(last)) {
        seq = *at;
        live = true;
      } else {
        for (const auto& e : store.events_after(last, 7)) {  // a small page: several pages are read
          seen.push_back(e.id);
          last = e.id;
        }
        continue;
      }
    }
    const auto batch = hub.wait_after(seq, 50);
    if (batch.overrun) {
      live = false;
      continue;
    }
    for (const auto& entry : batch.entries) {
      seq = entry.seq;
      if (entry.event.id == 0 || entry.event.id <= last) continue;
      seen.push_back(entry.event.id);
      last = entry.event.id;
    }
  }
  return seen;
}

TEST(GoniodEvents, ConcurrentAppendersPublishInIdOrder) {
  daemon::Store store(temp_db("events-order"));
  EventHub hub(100000);
  std::vector<std::int64_t> observed;
  EventLog log(store, hub, [&](const daemon::EventRecord& e) { observed.push_back(e.id); });
  constexpr int kThreads = 4, kEach = 250;
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t)
    threads.emplace_back([&, t] {
      for (int k = 0; k < kEach; ++k) log.append(t + 1, "note", "event " + std::to_string(k));
    });
  for (auto& th : threads) th.join();
  ASSERT_EQ(observed.size(), static_cast<std::size_t>(kThreads * kEach));
  for (std::size_t k = 1; k < observed.size(); ++k)
    ASSERT_LT(observed[k - 1], observed[k]) << "published out of order at " << k;
  const auto batch = hub.wait_after(0, 0);
  ASSERT_EQ(batch.entries.size(), observed.size());
  for (std::size_t k = 0; k < observed.size(); ++k) EXPECT_EQ(batch.entries[k].event.id, observed[k]);
}

TEST(GoniodEvents, AStoreWriteThatCarriesItsEventPublishesItInOrder) {
  daemon::Store store(temp_db("events-with"));
  EventHub hub;
  std::vector<std::int64_t> observed;
  EventLog log(store, hub, [&](const daemon::EventRecord& e) { observed.push_back(e.id); });
  log.append(0, "note", "before");
  daemon::EventRecord e = EventLog::make(0, "note", "carried");
  const std::int64_t id = log.write_with(e, [&](const daemon::EventRecord* ev) { return store.append_event(*ev); });
  EXPECT_GT(id, observed.front());
  // A write that takes no event (a refused transition) publishes nothing.
  daemon::EventRecord none = EventLog::make(0, "state", "refused");
  EXPECT_EQ(log.write_with(none, [](const daemon::EventRecord*) { return std::int64_t{0}; }), 0);
  ASSERT_EQ(observed.size(), 2u);
  EXPECT_EQ(observed[1], id);
  // A write that throws publishes nothing either.
  daemon::EventRecord thrown = EventLog::make(0, "state", "failed");
  EXPECT_THROW(log.write_with(thrown, [](const daemon::EventRecord*) -> std::int64_t { throw std::runtime_error("x"); }),
               std::runtime_error);
  EXPECT_EQ(observed.size(), 2u);
}

TEST(GoniodEvents, ASubscriberFromAnyPointGetsEveryLaterEventOnceFromStoreThenBuffer) {
  const std::string path = temp_db("events-catchup");
  std::int64_t before_start = 0;
  {
    // Events from an earlier goniod: only in the store.
    daemon::Store store(path);
    for (int k = 0; k < 40; ++k) before_start = store.append_event(EventLog::make(0, "old", "k"));
  }
  daemon::Store store(path);
  EventHub hub(16);  // small: most of what follows leaves the buffer
  EventLog log(store, hub);
  std::atomic<bool> done{false};
  std::int64_t last = 0;
  std::thread writer([&] {
    for (int k = 0; k < 300; ++k) last = log.append(1, "new", "k").id;
    done = true;
  });
  // Subscribers from the beginning, from inside the old events and from the first new one, while
  // the writer runs: each sees every later id exactly once, in order.
  writer.join();
  ASSERT_TRUE(done);
  const auto all = store.events_after(0, 100000);
  for (std::int64_t after : {std::int64_t{0}, before_start / 2, before_start, before_start + 1, last - 3}) {
    SCOPED_TRACE("after " + std::to_string(after));
    const auto seen = follow(store, hub, after, last);
    std::vector<std::int64_t> want;
    for (const auto& e : all)
      if (e.id > after) want.push_back(e.id);
    EXPECT_EQ(seen, want);
  }
  // The buffer alone cannot serve a subscriber from before it: it says so.
  EXPECT_FALSE(hub.locate(before_start).has_value());
  EXPECT_TRUE(hub.locate(last - 3).has_value());
}

TEST(GoniodEvents, ASlowSubscriberIsToldItFellBehindTheBuffer) {
  daemon::Store store(temp_db("events-overrun"));
  EventHub hub(16);
  EventLog log(store, hub);
  const std::int64_t first = log.append(0, "note", "first").id;
  const auto seq = hub.locate(first);
  ASSERT_TRUE(seq.has_value());
  for (int k = 0; k < 40; ++k) log.append(0, "note", "more");
  EXPECT_TRUE(hub.wait_after(*seq, 0).overrun) << "entries after the subscriber's left the buffer unannounced";
}

TEST(GoniodEvents, AnEventTheStoreCannotTakeStillGoesOutSayingSo) {
  const std::string path = temp_db("events-full");
  daemon::Store store(path);
  EventHub hub;
  EventLog log(store, hub);
  // Every insert into the event log fails (as on a full disk), through a trigger another
  // connection adds.
  sqlite3* other = nullptr;
  ASSERT_EQ(sqlite3_open(path.c_str(), &other), SQLITE_OK);
  ASSERT_EQ(sqlite3_exec(other,
                         "CREATE TRIGGER no_room BEFORE INSERT ON events "
                         "BEGIN SELECT RAISE(ABORT, 'database or disk is full'); END",
                         nullptr, nullptr, nullptr),
            SQLITE_OK);
  const daemon::EventRecord e = log.append(3, "fault", "the disk is full");
  sqlite3_close(other);
  EXPECT_EQ(e.id, 0);
  const auto batch = hub.wait_after(0, 0);
  ASSERT_EQ(batch.entries.size(), 1u);
  EXPECT_EQ(batch.entries[0].event.id, 0);
  EXPECT_EQ(batch.entries[0].event.message, "the disk is full");
  EXPECT_FALSE(batch.entries[0].event.data.value("stored", true));
  EXPECT_FALSE(batch.entries[0].event.data.value("store_error", "").empty());
}

}  // namespace
}  // namespace gonio::goniod
