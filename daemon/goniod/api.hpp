// goniod's HTTP API (docs/api.md): every path under /v1/, JSON bodies, a bearer token for every
// call that moves hardware or writes data, server-sent events for progress. cpp-httplib serves it
// on loopback by default.
#pragma once

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <deque>
#include <memory>
#include <mutex>
#include <string>

#include "engine.hpp"
#include "fitter.hpp"
#include "gonio/protocol/messages.hpp"

namespace httplib {
class Server;
}

namespace gonio::goniod {

// Fan-out of events to the live streams; each stream keeps a bounded backlog.
class EventHub {
 public:
  void publish(const daemon::EventRecord& event);
  // Events with id > after, waiting up to `wait_ms` for one; empty on timeout.
  std::vector<protocol::EventMessage> wait_after(std::int64_t after, int wait_ms);
  void close();

 private:
  std::mutex mutex_;
  std::condition_variable changed_;
  std::deque<protocol::EventMessage> recent_;  // the last few thousand, in id order
  bool closed_ = false;
};

protocol::EventMessage to_message(const daemon::EventRecord& e);

class Api {
 public:
  // Fits (POST /v1/runs/{id}/fits) run on `fitter`; the handler waits for them up to fit_wait.
  Api(const protocol::Rig& rig, daemon::Store& store, Engine& engine, EventHub& hub, Fitter& fitter,
      std::string token, std::chrono::milliseconds fit_wait = std::chrono::seconds(25));
  ~Api();
  // Binds host:port (port 0: any free port); returns the bound port or throws.
  int bind(const std::string& host, int port);
  void serve();  // blocks until stop()
  void stop();

 private:
  const protocol::Rig& rig_;
  daemon::Store& store_;
  Engine& engine_;
  EventHub& hub_;
  Fitter& fitter_;
  std::string token_;
  std::chrono::milliseconds fit_wait_;
  std::unique_ptr<httplib::Server> server_;
  std::atomic<bool> served_{false};  // serve() has returned
};

}  // namespace gonio::goniod
