// Probes of goniod's emergency stop from outside, shared by the end-to-end tests and the bench
// (bench/bench_estop_daemon.cpp): live event streams held open on raw sockets, and one emergency
// stop timed against gonio-sim's own record of it (its command log, on its rig clock, which
// SimulatedRig::sim_rig_time reads).
#pragma once

#include <atomic>
#include <cstdint>
#include <map>
#include <string>
#include <thread>
#include <vector>

#include <nlohmann/json.hpp>

#include "rig_harness.hpp"

namespace gonio::test {

// `count` clients following GET /v1/events, each on its own connection, read by one thread that
// drains what they receive. status(k) is the HTTP status the k-th stream was answered with
// (200 for a stream, 503 beyond goniod's cap).
class LiveStreams {
 public:
  LiveStreams(int port, int count);
  ~LiveStreams();
  LiveStreams(const LiveStreams&) = delete;
  LiveStreams& operator=(const LiveStreams&) = delete;
  const std::vector<int>& statuses() const { return statuses_; }
  int open_streams() const;  // answered 200 and still connected
  std::uint64_t bytes() const { return bytes_; }

 private:
  std::vector<int> fds_;
  std::vector<int> statuses_;
  std::atomic<bool> stop_{false};
  std::atomic<std::uint64_t> bytes_{0};
  std::thread reader_;
};

struct EstopAudit {
  int status = 0;              // HTTP status of POST /v1/estop
  nlohmann::json reply;
  double request_rig = 0;      // gonio-sim rig time when the request was sent
  double reply_wall = 0;       // wall seconds from sending to the reply
  std::map<std::string, double> stop_rig;  // each axis's first estop in the command log, rig time
  double last_stop_rig = 0;    // the last of them
  bool every_axis = false;     // every axis of the rig got one
  int commands_after = 0;      // move or home rows after the first stop row
  // Request to the last axis's stop on the wire, wall seconds (rig seconds / time scale).
  double latency_wall() const;
  double time_scale = 1;
};

// POSTs /v1/estop (with the token, the given body and content type), then waits (up to
// `wait_s` wall seconds, polling the command log file) until every axis shows an estop row.
EstopAudit estop_and_audit(SimulatedRig& rig, const std::string& body = "", const std::string& content_type = "",
                           double wait_s = 10);

// A copy of rigs/single-interface.toml, written into `dir`, with the detector arm on a controller
// of its own (a second Modbus TCP link, at 127.0.0.2): for faults on one link only.
std::string two_link_rig(const std::string& dir);

}  // namespace gonio::test
