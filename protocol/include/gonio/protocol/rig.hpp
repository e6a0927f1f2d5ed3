// The rig file (docs/rig-file.md): one TOML file describing the rig, read by goniod and gonio-sim
// alike, so the two always describe the same rig. Degrees, mm and nm in the file; radians, metres
// and seconds in this struct. parse_rig validates everything goniod uses before anything
// connects; the [simulator] table is gonio-sim's to read and check.
#pragma once

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "gonio/profile/controller_profile.hpp"
#include "gonio/protocol/profile_file.hpp"
#include "gonio/protocol/meter_profile.hpp"
#include "gonio/protocol/toml_reader.hpp"

namespace gonio::protocol {

// "FILE:LINE:COL: what is wrong (what to do)", from the one TOML reader (toml_reader.hpp).
class RigError : public TomlError {
 public:
  explicit RigError(const TomlError& error) : TomlError(error) {}
};

enum class Kinematics { in_plane, out_of_plane };
enum class AxisRole { sample_rotation, detector_arm, detector_elevation, sample_azimuth };
enum class AxisDriver { modbus_tcp, modbus_rtu };
enum class BacklashSide { below, above };  // approach every target from this side
using WordOrder = profile::WordOrder;  // of 32-bit values: the profile's, or the axis's word_order
using profile::to_string;
enum class ForbiddenKind { detector_near_source, sample_grazing, arm_collision };
enum class DetectorTransport { serial, tcp, usbtmc };
enum class LitFrom { air, glass };
enum class DetectorMode { power, radiance };
enum class BtdfConvention { incident, transmitted };

struct Limits {
  double min = 0.0;  // radians
  double max = 0.0;
  bool contains(double angle) const { return angle >= min && angle <= max; }
  bool operator==(const Limits&) const = default;
};

struct AxisConfig {
  std::string name;
  AxisRole role = AxisRole::sample_rotation;
  AxisDriver driver = AxisDriver::modbus_tcp;
  std::string endpoint;  // modbus-tcp: "host:port" (port 0: gonio-sim picks one); rtu: device path
  // The link's line settings. RTU only: baud, parity, data_bits, stop_bits, frame_gap; every
  // axis on one link (one RTU line, one TCP endpoint) gives the same values.
  int baud = 0;          // modbus-rtu only (0 for tcp)
  char parity = 'N';     // 'N', 'E' or 'O'
  int data_bits = 8;
  int stop_bits = 1;
  std::optional<double> frame_gap;  // seconds of silence between frames; empty: 3.5 characters
                                    // (1.75 ms above 19200 baud)
  double response_timeout = 0.2;    // seconds a request waits for its reply
  int unit = 1;          // Modbus unit id, 1..247 (0, broadcast, is refused: nothing replies)
  std::string profile = "gonio-default";  // the controller profile's name (docs/devices/)
  std::string profile_file;               // its file (absolute path) when not built in
  ProfileOverrides overrides;             // [axis.overrides]: what this axis changes in it
  // The profile the axis speaks: built in or from profile_file, with word_order and the
  // overrides applied, checked against its family. goniod's driver and gonio-sim's twin take it.
  profile::ControllerProfile controller;
  WordOrder word_order = WordOrder::high_first;  // = controller.word_order
  double steps_per_radian = 0.0;
  double speed = 0.0;         // rad/s
  double acceleration = 0.0;  // rad/s^2
  Limits soft_limits;         // radians; no target may lie outside
  Limits hard_limits;         // where the limit switches sit
  double home_position = 0.0;  // radians: where the home switch is
  bool absolute_encoder = false;
  double backlash = 0.0;  // radians of take-up travel
  BacklashSide backlash_side = BacklashSide::below;
  double in_position_window = 0.0;  // radians
  double settle = 0.0;              // seconds after in-position before a reading
  bool operator==(const AxisConfig&) const = default;
};

struct ForbiddenZone {
  std::string name;
  ForbiddenKind kind = ForbiddenKind::detector_near_source;
  // detector_near_source: the detector arm within min_separation of the source direction.
  // arm_collision: |angle(axes[0]) - angle(axes[1]) - offset| < min_separation (both arms turn
  // about the same vertical axis, so their lab angles must stay apart).
  double min_separation = 0.0;  // radians
  // sample_grazing: |theta_i| or |theta_o| within margin of 90 deg.
  double margin = 0.0;  // radians
  std::vector<std::string> axes;  // arm_collision: the two axis names
  double offset = 0.0;            // arm_collision: radians
  bool operator==(const ForbiddenZone&) const = default;
};

// [detector] and [monitor]: an instrument, its model (profiles/meters/<model>.toml, read by
// meter_profile.hpp) and its link. Keys a model does not use are refused; defaults come from the
// model's profile.
struct DetectorConfig {
  std::string model = kDefaultMeterModel;  // a meter profile's name
  DetectorTransport transport = DetectorTransport::tcp;
  std::string endpoint;  // serial: device path; tcp: "host:port" (port 0: gonio-sim picks);
                         // usbtmc: "VID:PID[:serial]" (hex)
  int baud = 0;          // serial only
  LineTerminator terminator = LineTerminator::lf;  // serial and tcp: the meter's line terminator
  SignalUnit unit = SignalUnit::ampere;  // of readings, ranges and darks (default: the model's)
  std::string identity;  // *IDN? must start with this (default: the model's)
  std::vector<double> ranges;  // full scale of each range, in `unit`, increasing (default: the model's)
  std::vector<double> gains;   // calibrated gain of each range (same length as ranges)
  double range_settle = 0.05;  // seconds after every range change (default: the model's)
  double timeout = 2.0;        // seconds per query
  int line_frequency = 0;      // Hz, 50 | 60: keithley models only (NPLC); 0 elsewhere
  double average_sample_time = 0.0;  // seconds a sample, thorlabs only (SENS:AVER:COUN); 0 elsewhere
  bool operator==(const DetectorConfig&) const = default;
};

// [monitor] (optional): the beam monitor, a second meter behind a beam splitter in front of the
// source. It is how the incident-beam reference is measured with the sample mounted: reference
// (in the arm detector's unit, direct beam, no sample) = monitor net reading / ratio. The ratio is
// calibrated once with the sample removed (docs/rig-file.md); it carries the conversion when the
// two instruments read in different units (a watt meter monitoring for a picoammeter: W per A).
struct MonitorConfig {
  DetectorConfig instrument;  // the same keys as [detector]
  double ratio = 1.0;         // monitor units per detector unit of the direct beam at the arm detector
  bool operator==(const MonitorConfig&) const = default;
};

struct ApertureConfig {
  double detector_radius = 0.0;    // metres: the detector's limiting aperture
  double detector_distance = 0.0;  // metres from the sample
  double source_divergence = 0.0;  // radians, half-angle of the incident beam
  // Half-angle the detector aperture subtends at the sample.
  double half_angle() const;
  bool operator==(const ApertureConfig&) const = default;
};

struct SampleConfig {
  std::string name;
  double index = 1.5;  // refractive index of the sample (and of the glass side)
  LitFrom lit_from = LitFrom::air;
  double hemisphere_index = 1.5;  // the index-matched hemisphere
  DetectorMode detector_mode = DetectorMode::power;
  BtdfConvention btdf_convention = BtdfConvention::incident;
  double wavelength = 633e-9;  // metres
  bool isotropic = true;
  bool operator==(const SampleConfig&) const = default;
};

struct StorageConfig {
  std::string path = "gonio.db";
  bool operator==(const StorageConfig&) const = default;
};

struct ApiConfig {
  std::string listen = "127.0.0.1:8750";
  std::string token_file = "goniod.token";
  // POST /v1/estop refused without the token (docs/safety.md); false: a stop anyone who can reach
  // goniod may press, from the web page without the token too.
  bool estop_needs_token = true;
  bool operator==(const ApiConfig&) const = default;
};

// [planner] (optional): bounds on what a plan may ask of this rig.
struct PlannerConfig {
  // Points a plan may expand to, counted before it is expanded (daemon/planner count_points).
  std::uint64_t max_points = 20000;
  bool operator==(const PlannerConfig&) const = default;
};

struct Rig {
  std::string name;
  Kinematics kinematics = Kinematics::in_plane;
  std::vector<AxisConfig> axes;
  std::vector<ForbiddenZone> forbidden;
  DetectorConfig detector;
  std::optional<MonitorConfig> monitor;
  ApertureConfig aperture;
  SampleConfig sample;
  StorageConfig storage;
  ApiConfig api;
  PlannerConfig planner;
  // [simulator] is gonio-sim's (simulators/include/gonio/sim/sim_config.hpp): parse_rig accepts
  // the table without reading it, and to_toml does not write it.
  std::string source_name;  // the file it was read from (not compared)

  // The axis with this role, or nullptr.
  const AxisConfig* axis(AxisRole role) const;
  const AxisConfig* axis_named(std::string_view axis_name) const;
};

// Parses and validates a rig file; throws RigError naming FILE:LINE:COL, what is wrong and what
// to do. source_name is the file name used in messages.
Rig parse_rig(std::string_view text, const std::string& source_name);
// Reads the file and parses it; a file that cannot be read is a RigError too.
Rig load_rig(const std::string& path);

// A complete rig file that parses back to the same Rig (to within rounding of degree conversions).
// It has no [simulator] table: goniod's run snapshots keep what goniod uses; gonio-sim's
// --write-rig appends its own table (sim_config.hpp).
std::string to_toml(const Rig& rig);
// The rig in the API's units (degrees, mm, nm), for GET /v1/rig.
nlohmann::json to_json(const Rig& rig);

// Names as written in the rig file ("in-plane", "sample_rotation", "modbus-tcp", ...).
const char* to_string(Kinematics value);
const char* to_string(AxisRole value);
const char* to_string(AxisDriver value);
const char* to_string(BacklashSide value);
const char* to_string(ForbiddenKind value);
const char* to_string(DetectorTransport value);
const char* to_string(LitFrom value);
const char* to_string(DetectorMode value);
const char* to_string(BtdfConvention value);
std::optional<LitFrom> lit_from_from_string(std::string_view name);

// "host:port" split; throws std::invalid_argument on a malformed endpoint.
struct HostPort {
  std::string host;
  int port = 0;
};
HostPort split_host_port(const std::string& endpoint);

// An endpoint as two spellings of one controller share it, as far as that can be told without
// the network or the file system: for TCP the host lower-cased, without [] or trailing dots, and
// the port as a number ("LocalHost.:0502" -> "localhost:502"); for RTU the device path lexically
// normalised ("/dev//ttyUSB0" -> "/dev/ttyUSB0"). A malformed TCP endpoint comes back as written.
// goniod's rig_checks also resolve host names and links.
std::string normalised_endpoint(AxisDriver driver, const std::string& endpoint);

}  // namespace gonio::protocol
