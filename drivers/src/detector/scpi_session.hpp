// One SCPI conversation over a LineTransport, shared by every meter dialect: a query and its reply
// (control bytes refused, stale input dropped after a timeout or a garbled reply), a command, the
// error queue, and whether the link was lost since the dialect last configured the meter.
#pragma once

#include <memory>
#include <string>

#include "gonio/drivers/detector.hpp"

namespace gonio::drivers::detail {

class ScpiSession {
 public:
  // lose_on_timeout: a meter that stops answering may have been power-cycled (its settings are
  // gone), so a timeout, like a lost link, asks for a new connect sequence.
  ScpiSession(std::unique_ptr<LineTransport> transport, bool lose_on_timeout)
      : transport_(std::move(transport)), lose_on_timeout_(lose_on_timeout) {}

  Result<std::string> query(const std::string& command, double timeout_seconds);
  Status send(const std::string& command);
  // The error queue's oldest entry: ok for `0,...`, else an exception naming `after`.
  Status check_errors(const std::string& error_query, const std::string& after, double timeout_seconds);

  // True once after the link was lost (or a reply did not come, with lose_on_timeout).
  bool take_lost() {
    const bool was = lost_;
    lost_ = false;
    return was;
  }
  bool lost() const { return lost_; }
  void mark_lost() { lost_ = true; }
  LineTransport& transport() { return *transport_; }
  std::string describe() const { return transport_->describe(); }

 private:
  void note(const DeviceError& error);
  std::unique_ptr<LineTransport> transport_;
  bool lose_on_timeout_ = false;
  bool lost_ = false;
};

}  // namespace gonio::drivers::detail
