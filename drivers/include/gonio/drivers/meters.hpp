// The meter models behind the Detector trait: one small dialect strategy each (connect sequence,
// identity check, ranges, integration, reading and its parsing, overload), with everything that can
// be data in a MeterModel (profiles/meters/<model>.toml, which the daemon reads with the one TOML
// reader and hands over: this library reads no files). Dialects:
//   gonio-scpi            the reference GONIO,PD-300 (ScpiDetector, docs/detector-protocol.md)
//   keithley-picoammeter  Keithley 6485 / 6487 (docs/devices/keithley-6485.md)
//   thorlabs-power-meter  Thorlabs PM100D / PM100A / PM100USB / PM400 (docs/devices/thorlabs-pm100.md)
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

#include "gonio/drivers/detector.hpp"

namespace gonio::drivers {

namespace detail {
class ScpiSession;
}

enum class MeterDialect { gonio_scpi, keithley_picoammeter, thorlabs_power_meter, srs_lockin };

// A model's facts, as its profile file gives them (protocol::MeterProfile, copied by the daemon).
struct MeterModel {
  std::string name;         // "keithley-6485"
  MeterDialect dialect = MeterDialect::gonio_scpi;
  std::string description;  // "Keithley 6485 picoammeter"
  std::string unit = "A";   // the unit its readings are in
  std::string identity;     // *IDN? starts with this
  std::vector<std::string> models;  // when not empty: the *IDN? model field must be one of them
  std::optional<double> overflow;   // a reading this large in magnitude is the over-range code
  double zero_tolerance = 0.0;      // keithley: |zero-check reading| / full scale that means the zero is lost
  std::map<std::string, std::string> commands;  // name -> command text, "{}" where the value goes
  double nplc_min = 0.0, nplc_max_50hz = 0.0, nplc_max_60hz = 0.0;  // keithley
  std::int64_t average_max_count = 0;                              // thorlabs
  std::vector<std::pair<std::uint16_t, std::string>> usb_products;  // thorlabs: PID -> model

  // The command `command_name` with "{}" replaced by `value`; empty when the model has none.
  std::string command(const std::string& command_name, const std::string& value = {}) const;
  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// One instrument's settings from the rig file ([detector] or [monitor]) and what the model needs
// of the rest of the rig.
struct MeterOptions {
  std::string table = "[detector]";  // where the settings are, for messages
  std::string identity_prefix;       // *IDN? must start with this (rig: identity)
  // The other models' names and identities, so a refusal names the model that is there.
  std::vector<std::pair<std::string, std::string>> other_models;
  std::vector<double> ranges;        // full scale of each range, range 0 most sensitive
  double range_settle = 0.05;        // wall seconds waited after a range change
  double timeout = 2.0;              // seconds per query, on top of the integration time
  int max_auto_range_steps = 8;      // re-reads after auto-range changes before giving up
  int line_frequency = 0;            // keithley: Hz (50 | 60)
  double wavelength = 0.0;           // thorlabs: metres, the rig's [sample] wavelength (0: leave it)
  double average_sample_time = 0.0;  // thorlabs: seconds per averaged sample
  std::uint16_t usb_product_id = 0;  // thorlabs: the endpoint's PID, to name the product in notes

  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
};

// Builds the model's dialect over `transport`; the gonio-scpi dialect is ScpiDetector.
// Nothing is sent until configure().
std::unique_ptr<Detector> make_meter(const MeterModel& model, std::unique_ptr<LineTransport> transport,
                                     MeterOptions options);

// Tolerant parse of a meter's reading: the first comma-separated element, optionally followed by
// the unit suffix `unit` ("A": "1.234E-3A"), is the value; further elements (a Keithley's
// timestamp and status, "1.234E-3A,567,89") are ignored. Blanks around the element are allowed;
// anything else in it (a garbled or empty reply, nan, inf, hex) is a retryable protocol error.
Result<double> parse_meter_value(std::string_view reply, std::string_view unit);

// The index of the range whose full scale `value` names (a meter's range query: the nominal full
// scale or its 5 % over-range, "2.100000E-09" for 2e-9), or an error naming the rig setting.
Result<int> range_index(double value, const std::vector<double>& ranges, const std::string& table);

// A Thorlabs sensor head's SYST:SENS:IDN? reply: name, serial, calibration message, type,
// subtype, flags (1 power, 2 energy, 16 response settable, 32 wavelength settable, 64 tau settable,
// 256 temperature sensor).
struct ThorlabsSensor {
  std::string name, serial, calibration;
  int type = 0, subtype = 0;
  unsigned flags = 0;
  bool power() const { return flags & 1u; }
  bool wavelength_settable() const { return flags & 32u; }
  std::string describe() const;  // "S120C serial 12345678 (calibrated 12-Mar-2021)"
};
Result<ThorlabsSensor> parse_thorlabs_sensor(std::string_view reply);

// Keithley 6485 / 6487 (keithley-picoammeter). Connect: *IDN? checked (before anything is sent
// that changes the meter), *RST, *CLS, FORM:ELEM READ, SYST:LFR, the 6487's source off, then the
// zero correction (SYST:ZCH ON, the most sensitive range, SYST:ZCOR:ACQ, SYST:ZCH OFF,
// SYST:ZCOR ON), the error queue checked. Integration is NPLC = seconds x line frequency, clamped
// to the model's limits. An overflow (+9.9E37) on a fixed range moves one range up and reads
// again; on the top range or with auto-range it is reported as overload. The dark reading is a
// zero-check reading (input shunted: the meter's offset, not a photodiode's dark current); one
// beyond zero_tolerance means the zero correction was lost, and it is acquired again.
class KeithleyPicoammeter final : public Detector {
 public:
  KeithleyPicoammeter(MeterModel model, std::unique_ptr<LineTransport> transport, MeterOptions options);
  ~KeithleyPicoammeter() override;

  Result<DetectorInfo> configure() override;
  Status set_range(int range) override;
  Status set_auto_range(bool on) override;
  Result<double> set_integration(double seconds) override;
  Result<DetectorReading> read() override;
  Result<DetectorReading> read_dark() override;

  int zero_acquisitions() const { return zero_acquisitions_; }  // at connect and after a lost zero
  double nplc() const { return nplc_; }
  int range() const { return range_; }

 private:
  Status ensure_configured();
  Status apply_range(int range);
  Result<int> query_range();
  Status acquire_zero();
  Result<double> read_value(double timeout);
  Result<DetectorReading> zero_check_reading();

  MeterModel model_;
  MeterOptions options_;
  std::unique_ptr<detail::ScpiSession> session_;
  DetectorInfo info_;
  bool configured_ = false;
  int range_ = 0;
  bool auto_range_ = false;
  double nplc_ = 1.0;
  int zero_acquisitions_ = 0;
  std::optional<int> wanted_range_;
  std::optional<bool> wanted_auto_;
  std::optional<double> wanted_integration_;
};

// Thorlabs PM100D / PM100A / PM100USB / PM400 (thorlabs-power-meter). Connect: *IDN? checked
// (maker and model), *RST, *CLS, the sensor head's identity (SYST:SENS:IDN?: a power sensor, kept
// in DetectorInfo::sensor), SENS:POW:UNIT W, the wavelength correction from the rig's [sample]
// wavelength within the sensor's SENS:CORR:WAV? MIN..MAX, the averaging count, the error queue.
// Integration is SENS:AVER:COUN = seconds / average_sample_time. Readings are MEAS:POW? in watts;
// after a range change (set, or the meter's auto-range) the interruption of range_settle is waited
// out and a reading taken across it is read again.
class ThorlabsPowerMeter final : public Detector {
 public:
  ThorlabsPowerMeter(MeterModel model, std::unique_ptr<LineTransport> transport, MeterOptions options);
  ~ThorlabsPowerMeter() override;

  Result<DetectorInfo> configure() override;
  Status set_range(int range) override;
  Status set_auto_range(bool on) override;
  Result<double> set_integration(double seconds) override;
  Result<DetectorReading> read() override;
  Result<DetectorReading> read_dark() override;

  std::int64_t average_count() const { return average_count_; }
  int range() const { return range_; }

 private:
  Status ensure_configured();
  Status apply_range(int range);
  Status apply_auto(bool on);
  Result<int> query_range();

  MeterModel model_;
  MeterOptions options_;
  std::unique_ptr<detail::ScpiSession> session_;
  DetectorInfo info_;
  bool configured_ = false;
  int range_ = 0;
  bool range_known_ = false;  // range_ is the meter's (false from each connect until a range is set)
  bool auto_range_ = false;
  std::int64_t average_count_ = 1;
  std::optional<int> wanted_range_;
  std::optional<bool> wanted_auto_;
  std::optional<double> wanted_integration_;
};

}  // namespace gonio::drivers
