// goniod's HTTP API (docs/api.md): every path under /v1/, JSON bodies, a bearer token for every
// call that moves hardware or writes data, server-sent events for progress. cpp-httplib serves it,
// each connection on a thread of its own (http_workers.hpp), so neither live streams nor long
// requests can hold the thread an emergency stop, pause or abort needs; the emergency stop is
// taken before the request body is even read, whatever the body is.
#pragma once

#include <atomic>
#include <chrono>
#include <memory>
#include <string>

#include "events.hpp"
#include "fitter.hpp"
#include "gonio/protocol/messages.hpp"
#include "scheduler.hpp"

namespace httplib {
class Server;
}

namespace gonio::goniod {

class ElasticTaskQueue;

struct ApiOptions {
  std::chrono::milliseconds fit_wait{25000};  // POST .../fits waits this long for the fit, then 202
  int max_streams = 32;    // live event streams (GET /v1/events); beyond: 503
  int max_fit_waits = 4;   // POST .../fits requests waiting for their fit at once; beyond: 202 at once
};

class Api {
 public:
  Api(const protocol::Rig& rig, daemon::Store& store, Scheduler& scheduler, EventHub& hub, Fitter& fitter,
      std::string token, ApiOptions options = {});
  ~Api();
  // Binds host:port (port 0: any free port); returns the bound port or throws.
  int bind(const std::string& host, int port);
  void serve();  // blocks until stop()
  void stop();

 private:
  void add_routes();

  const protocol::Rig& rig_;
  daemon::Store& store_;
  Scheduler& scheduler_;
  EventHub& hub_;
  Fitter& fitter_;
  std::string token_;
  ApiOptions options_;
  std::unique_ptr<httplib::Server> server_;
  std::atomic<int> streams_{0};
  std::atomic<int> fit_waits_{0};
  std::atomic<bool> served_{false};  // serve() has returned
};

}  // namespace gonio::goniod
