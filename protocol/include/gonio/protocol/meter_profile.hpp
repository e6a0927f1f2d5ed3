// Meter profiles (profiles/meters/<model>.toml): what a detector model's dialect needs that can be
// data - identity, units, range table, line settings, command strings, integration limits, USB
// ids - read with the one TOML reader. The files are compiled into the program (CMake embeds
// them), so goniod's driver and gonio-sim's twin read one definition and cannot drift apart. The
// semantics (connect sequence, reply parsing, overflow handling) are the dialect's code
// (drivers/src/detector/, simulators/src/detector/); docs/adding-a-device.md says which is which.
#pragma once

#include <cstdint>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include "gonio/protocol/toml_reader.hpp"

namespace gonio::protocol {

// The unit an instrument's readings are in (rig: [detector] unit). Readings, ranges, darks and
// the monitor ratio are in it; the reduction is a ratio, so it works in any of them.
enum class SignalUnit { ampere, watt, volt };
const char* to_string(SignalUnit unit);                       // "A" | "W" | "V"
std::optional<SignalUnit> signal_unit_from_string(std::string_view name);

// Line terminator of a serial or raw-TCP instrument (a front-panel setting on the Keithleys).
enum class LineTerminator { lf, cr, crlf, lfcr };
const char* to_string(LineTerminator terminator);             // "LF" | "CR" | "CRLF" | "LFCR"
std::string terminator_bytes(LineTerminator terminator);      // "\n", "\r", "\r\n", "\n\r"

// One dialect: a strategy in the drivers and a twin in gonio-sim.
enum class MeterDialect { gonio_scpi, keithley_picoammeter, thorlabs_power_meter, srs_lockin };
const char* to_string(MeterDialect dialect);  // "gonio-scpi", "keithley-picoammeter", ...

class MeterProfileError : public TomlError {
 public:
  explicit MeterProfileError(const TomlError& error) : TomlError(error) {}
};

struct UsbProduct {
  std::uint16_t product_id = 0;
  std::string name;  // the model the PID stands for ("PM100D")
  bool dfu = false;  // the PID of the variant with a firmware-update interface
  bool operator==(const UsbProduct&) const = default;
};

struct MeterProfile {
  std::string name;         // the rig file's model = "NAME"
  MeterDialect dialect = MeterDialect::gonio_scpi;
  std::string description;  // for messages and docs
  std::vector<SignalUnit> units;  // the units it can read in; the first is the default
  std::vector<std::string> transports;  // "serial" | "tcp" | "usbtmc"
  std::string identity;     // *IDN? must start with this (the rig's identity default)
  std::vector<std::string> models;  // when not empty: the *IDN? model field (2nd) must be one
  std::string idn;          // a real unit's full *IDN? reply: what the twin answers
  std::string sensor_idn;   // thorlabs: a real sensor's SYST:SENS:IDN? reply (the twin's)
  LineTerminator terminator = LineTerminator::lf;  // default of [detector] terminator
  int baud = 0;             // default of [detector] baud (0: the rig must give it)
  std::vector<double> ranges;  // nominal full scales; empty: the rig file lists them
  double range_settle = 0.05;  // seconds after a range change (default of [detector] range_settle)
  std::optional<double> overflow;  // a reading this large (in magnitude) is the over-range code
  double zero_tolerance = 0.0;  // keithley: |zero-check reading| / full scale that means the zero is lost
  std::map<std::string, std::string> commands;  // name -> command, "{}" where the value goes
  // keithley: NPLC limits by line frequency.
  double nplc_min = 0.0, nplc_max_50hz = 0.0, nplc_max_60hz = 0.0;
  // thorlabs: averaging (SENS:AVER:COUN) sample time and largest count.
  double average_sample_time = 0.0;
  std::int64_t average_max_count = 0;
  std::optional<std::uint16_t> usb_vendor_id;
  std::vector<UsbProduct> usb_products;
  std::string source;  // the file it was read from

  // The command named `name` with its "{}" replaced by `value` (empty: the plain command).
  // Throws std::out_of_range for a name the profile does not have (the parser checked the
  // dialect's names, so that is a programmer error).
  std::string command(const std::string& command_name, const std::string& value = {}) const;
  bool has_command(const std::string& command_name) const { return commands.count(command_name) != 0; }
  const UsbProduct* usb_product(std::uint16_t product_id) const;
  bool reads_in(SignalUnit unit) const;
  bool uses_transport(std::string_view transport) const;
};

// Parses one profile; throws MeterProfileError (FILE:LINE:COL: what is wrong (what to do)).
MeterProfile parse_meter_profile(std::string_view text, const std::string& source_name);

// The profiles compiled in (profiles/meters/*.toml), by name; parsed once, on first use.
const std::vector<std::string>& meter_profile_names();
const MeterProfile* find_meter_profile(std::string_view name);  // nullptr: unknown
// The default model of [detector] and [monitor].
inline constexpr const char* kDefaultMeterModel = "gonio-pd300";

}  // namespace gonio::protocol
