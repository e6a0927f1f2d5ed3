// The simulated detectors at the wire: one SimDetector is one instrument, of a model whose twin
// (a small dialect of its own, simulators/src/detector/twin_*.cpp) speaks what the real meter
// speaks: the invented GONIO,PD-300 reference (docs/detector-protocol.md), a Keithley 6485 / 6487
// picoammeter, a Thorlabs PM100 power meter. The servers below put it on a TCP port and on a pty
// (the USBTMC device lives in the tests, under umockdev: tests/support/usbtmc_device.hpp).
//
// Input model (docs/detector-protocol.md, "Simulated detector"): for an input I_true (photocurrent,
// or optical power for a power meter: the instrument's unit) and dark current I_dark, one reading
// integrated over t seconds is
//   I = I_true (1 + relative_noise N1) + I_dark + sqrt(2 q I B) N2 + read_noise N3,  B = 1/(2 t)
// (shot noise over the bandwidth of a t-second boxcar, in amperes only), which each twin then
// ranges, quantises, clips or flags as its meter does.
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
#include <utility>
#include <vector>

#include "gonio/sim/clock.hpp"
#include "gonio/sim/faults.hpp"

namespace gonio::sim {

// Which twin answers (the meter profile's dialect).
enum class SimDialect { gonio_scpi, keithley, thorlabs };

struct SimDetectorConfig {
  SimDialect dialect = SimDialect::gonio_scpi;
  std::string identity = "GONIO,PD-300,SIM0001,0.1";  // the full *IDN? reply
  std::vector<double> full_scale;  // per range, range 0 most sensitive (rig: [detector].ranges)
  std::vector<double> gains;       // per range; empty = all 1 (rig: [detector].gains)
  double range_settle = 0.05;      // rig seconds after a range change before readings are right
  double dark_current = 0.0;       // in the instrument's unit
  double read_noise = 0.0;         // in the instrument's unit, rms per reading
  double relative_noise = 0.0;     // fraction rms of the input per reading (source flicker)
  bool shot_noise = true;          // applied to amperes only (shot_noise_amperes)
  bool shot_noise_amperes = true;  // false: the input is not a current (a power meter's watts)
  int adc_bits = 20;               // quantisation step = full_scale / 2^adc_bits
  double default_integration = 0.1;  // seconds, after *RST
  std::string terminator = "\n";  // ends every reply (the meter's setting); commands may end in CR or LF
  // keithley
  int line_frequency = 60;         // Hz of the mains the meter sits on
  double nplc_min = 0.01, nplc_max_50hz = 5.0, nplc_max_60hz = 6.0;
  double overflow = 9.9e37;        // the over-range reading (keithley, thorlabs)
  double input_offset = 3e-12;     // keithley: amperes the input reads with zero check on, uncorrected
  double zero_shift = 2e-10;       // keithley: how far detector.zero_lost moves that offset
  bool voltage_source = false;     // keithley 6487: SOUR:VOLT commands exist
  // thorlabs
  std::string sensor_identity;     // SYST:SENS:IDN?
  double average_sample_time = 3e-3;
  std::int64_t average_max_count = 10000;
  double wavelength_min = 400.0, wavelength_max = 1100.0;  // nm, the sensor's calibration
  double source_wavelength = 633.0;  // nm the light has (rig: [sample] wavelength)
  double initial_wavelength = 1064.0;  // nm stored in the meter before anyone sets it

  // Empty when valid, else what is wrong (e.g. "full_scale must be increasing").
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// What a transport does with one reply: send it, send it without its terminator (truncated), drop
// the line for `down_seconds` rig seconds (disconnect) instead of replying, or power-cycle the
// instrument (no reply; it is quiet for `down_seconds`, then answers from its power-on state:
// a serial line goes quiet, a USB device leaves the bus and enumerates again).
struct SimReply {
  enum class Action { none, send, send_truncated, disconnect, power_cycle };
  Action action = Action::none;  // none: the command has no reply
  std::string text;              // without the terminator
  double down_seconds = 0.0;     // disconnect and power_cycle
};

namespace detail {
class Twin;
}

class SimDetector {
 public:
  // true_current: the noiseless input (in the instrument's unit) for the rig's present geometry,
  // supplied by the main program; dark current is added here. shutter_closed (may be null): true
  // while the rig's shutter blocks the beam, so a reading sees only the dark current. Throws
  // std::invalid_argument on an invalid config (SimDetectorConfig::validate).
  SimDetector(SimDetectorConfig config, const VirtualClock& clock, FaultScript& faults,
              std::function<double()> true_current, std::function<bool()> shutter_closed,
              std::uint64_t seed);
  ~SimDetector();

  // One command line in (without terminator; several commands may be joined by ';'), the reply
  // and what to do with it out. Every query (a command that replies) counts one
  // FaultSite::detector event. Readings block for their integration time on the virtual clock.
  // Thread-safe (one instrument: commands are serialised).
  SimReply respond(const std::string& command_line);

  // Convenience: respond() ignoring faults' transport actions; "" when there is no reply.
  std::string handle(const std::string& command_line);

  // For tests: readings whose integration started while a range change was still settling (the
  // reading that made an auto-range switch is one: a driver discards it), and the auto-range
  // switches. More of the first than of the second: a driver read before a settle was over.
  std::int64_t reads_during_settle() const { return reads_during_settle_.load(); }
  std::int64_t auto_range_changes() const { return auto_range_changes_.load(); }
  std::int64_t queries() const { return queries_.load(); }
  std::int64_t zero_acquisitions() const { return zero_acquisitions_.load(); }  // keithley SYST:ZCOR:ACQ
  std::int64_t power_cycles() const { return power_cycles_.load(); }
  // Rig time at which the last query was answered (0 before any): where a sweep's work ended.
  double last_reply_rig_time() const { return last_reply_.load(); }
  const SimDetectorConfig& config() const { return config_; }
  const VirtualClock& clock() const { return clock_; }

  // --- for the twins (called with the instrument's lock held) ---
  // One noisy input sample integrated over `integration` seconds (the model above); `blocked`:
  // the beam does not reach the input (a closed shutter, a shunted input).
  double input(bool blocked, double integration);
  bool take_saturation();  // a scripted detector.saturate is pending for this reading
  void count_read_during_settle() { ++reads_during_settle_; }
  void count_auto_range_change() { ++auto_range_changes_; }
  void count_zero_acquisition() { ++zero_acquisitions_; }
  void push_error(int code, const std::string& text);  // SCPI error queue (16 deep)
  std::string pop_error();                              // "0,\"No error\"" or "code,\"text\""
  void clear_errors() { errors_.clear(); }
  std::mt19937_64& rng() { return rng_; }

 private:
  SimDetectorConfig config_;
  const VirtualClock& clock_;
  FaultScript& faults_;
  std::function<double()> true_current_;
  std::function<bool()> shutter_closed_;
  std::mt19937_64 rng_;
  std::mutex mutex_;
  std::unique_ptr<detail::Twin> twin_;
  int saturate_pending_ = 0;
  double quiet_until_ = -1.0;  // rig time: a power-cycled meter answers nothing before it
  std::vector<std::pair<int, std::string>> errors_;
  std::atomic<std::int64_t> reads_during_settle_{0};
  std::atomic<std::int64_t> auto_range_changes_{0};
  std::atomic<std::int64_t> queries_{0};
  std::atomic<std::int64_t> zero_acquisitions_{0};
  std::atomic<std::int64_t> power_cycles_{0};
  std::atomic<double> last_reply_{0.0};
};

// The detector on TCP (as a serial device server exposes it): one line per command, replies
// ended by the config's terminator; several clients may connect, commands are serialised by the SimDetector. On a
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
