// The simulated detector at the wire: a photodiode amplifier with switchable ranges that speaks the
// SCPI-style command set of docs/detector-protocol.md. One SimDetector is the instrument; the servers
// below put it on a TCP port and on a pty (the USBTMC twin lives in the tests, under umockdev).
//
// Reading model (docs/detector-protocol.md, "Simulated detector"): for photocurrent I_true and dark
// current I_dark, one reading integrated over t seconds is
//   I = I_true (1 + relative_noise N1) + I_dark + sqrt(2 q I B) N2 + read_noise N3,  B = 1/(2 t)
// (shot noise over the bandwidth of a t-second boxcar), times the gain of the range, quantised to
// full_scale / 2^adc_bits, clipped at +-full_scale with the overload flag set above it.
#pragma once

#include <atomic>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <optional>
#include <random>
#include <string>
#include <thread>
#include <vector>

#include "gonio/sim/clock.hpp"
#include "gonio/sim/faults.hpp"

namespace gonio::sim {

struct SimDetectorConfig {
  std::string identity = "GONIO,PD-300,SIM0001,0.1";  // the full *IDN? reply
  std::vector<double> full_scale;  // amperes per range, range 0 most sensitive (rig: [detector].ranges)
  std::vector<double> gains;       // per range; empty = all 1 (rig: [detector].gains)
  double range_settle = 0.05;      // rig seconds after a range change before readings are right
  double dark_current = 0.0;       // amperes
  double read_noise = 0.0;         // amperes rms per reading
  double relative_noise = 0.0;     // fraction rms of the photocurrent per reading (source flicker)
  bool shot_noise = true;
  int adc_bits = 20;               // quantisation step = full_scale / 2^adc_bits
  double default_integration = 0.1;  // seconds, after *RST

  // Empty when valid, else what is wrong (e.g. "full_scale must be increasing").
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// What a transport does with one reply: send it, send it without its terminator (truncated), or
// drop the line for `down_seconds` rig seconds (disconnect) instead of replying.
struct SimReply {
  enum class Action { none, send, send_truncated, disconnect };
  Action action = Action::none;  // none: the command has no reply
  std::string text;              // without the terminator
  double down_seconds = 0.0;     // disconnect only
};

class SimDetector {
 public:
  // true_current: the noiseless photocurrent (amperes) for the rig's present geometry, supplied by
  // the main program; dark current is added here. shutter_closed (may be null): true while the rig's
  // shutter blocks the beam, so READ? sees only the dark current. Throws std::invalid_argument on an
  // invalid config (SimDetectorConfig::validate).
  SimDetector(SimDetectorConfig config, const VirtualClock& clock, FaultScript& faults,
              std::function<double()> true_current, std::function<bool()> shutter_closed,
              std::uint64_t seed);

  // One command line in (without terminator), the reply and what to do with it out. Every query
  // (a command that replies) counts one FaultSite::detector event. READ? and DARK? block for the
  // integration time on the virtual clock. Thread-safe (one instrument: commands are serialised).
  SimReply respond(const std::string& command_line);

  // Convenience: respond() ignoring faults' transport actions; "" when there is no reply.
  std::string handle(const std::string& command_line);

  // For tests: readings whose integration started while a range change was still settling (the
  // reading that made an auto-range switch is one: a driver discards it), and the auto-range
  // switches. More of the first than of the second: a driver read before a settle was over.
  std::int64_t reads_during_settle() const { return reads_during_settle_.load(); }
  std::int64_t auto_range_changes() const { return auto_range_changes_.load(); }
  std::int64_t queries() const { return queries_.load(); }
  // Rig time at which the last query was answered (0 before any): where a sweep's work ended.
  double last_reply_rig_time() const { return last_reply_.load(); }
  const SimDetectorConfig& config() const { return config_; }
  const VirtualClock& clock() const { return clock_; }

 private:
  struct Measured { double value; int range; bool overload; };
  std::string dispatch(const std::string& command, const std::string& argument, bool query,
                       bool& has_reply);
  Measured measure(bool dark);
  double noisy_current(bool dark);
  Measured quantise(double current, int range) const;
  void push_error(int code, const std::string& text);
  void reset();

  SimDetectorConfig config_;
  const VirtualClock& clock_;
  FaultScript& faults_;
  std::function<double()> true_current_;
  std::function<bool()> shutter_closed_;
  std::mt19937_64 rng_;
  std::mutex mutex_;
  int range_ = 0;
  bool auto_range_ = false;
  double integration_ = 0.1;
  double settled_at_ = 0.0;  // rig time when the last range change has settled
  int saturate_pending_ = 0;
  std::vector<std::pair<int, std::string>> errors_;
  std::atomic<std::int64_t> reads_during_settle_{0};
  std::atomic<std::int64_t> auto_range_changes_{0};
  std::atomic<std::int64_t> queries_{0};
  std::atomic<double> last_reply_{0.0};
};

// The detector on TCP (as a serial device server exposes it): one line per command, "\n"
// terminated; several clients may connect, commands are serialised by the SimDetector. On a
// disconnect fault every client is closed and the port refuses connections for the fault's
// duration (rig seconds), then listens again on the same port.
class DetectorTcpServer {
 public:
  explicit DetectorTcpServer(SimDetector& detector);
  ~DetectorTcpServer();
  DetectorTcpServer(const DetectorTcpServer&) = delete;
  DetectorTcpServer& operator=(const DetectorTcpServer&) = delete;

  // Binds host:port (port 0: any free port) and serves on a thread; returns the bound port.
  // Throws std::runtime_error naming the address and the errno text.
  int start(const std::string& host, int port);
  void stop();  // closes every connection and joins the threads; idempotent
  int port() const { return port_; }

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
  int port_ = 0;
};

// The detector on a pseudo-terminal. start() returns the slave path (/dev/pts/N). On a disconnect
// fault the master is closed (the line hangs up: the client's writes fail, reads see nothing); after
// the fault's duration a new pty appears, usually at a different /dev/pts/N. Give a link_path to
// have a stable name: it is kept a symlink to the current slave (a driver that resolves symlinks
// reconnects through it, as through a udev /dev/serial/by-id link).
class DetectorPtyServer {
 public:
  explicit DetectorPtyServer(SimDetector& detector);
  ~DetectorPtyServer();
  DetectorPtyServer(const DetectorPtyServer&) = delete;
  DetectorPtyServer& operator=(const DetectorPtyServer&) = delete;

  // Throws std::runtime_error with the errno text when no pty can be opened.
  std::string start(const std::string& link_path = "");
  void stop();
  std::string slave_path() const;  // the current one (changes after a disconnect fault)

 private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gonio::sim
