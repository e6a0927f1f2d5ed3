// [detector] / [monitor] reader and writer (instrument.hpp).
#include "instrument.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <stdexcept>

namespace gonio::protocol::detail {

const Names<DetectorTransport> kTransports = {{"serial", DetectorTransport::serial},
                                              {"tcp", DetectorTransport::tcp},
                                              {"usbtmc", DetectorTransport::usbtmc}};

const std::vector<std::string> kInstrumentKeys = {
    "model",  "transport", "endpoint",     "baud",    "terminator",     "unit",
    "identity", "ranges",  "gains",        "range_settle", "timeout",   "line_frequency",
    "average_sample_time"};

namespace {

constexpr std::int64_t kMaxBaud = 4'000'000;

const Names<SignalUnit> kUnits = {{"A", SignalUnit::ampere}, {"W", SignalUnit::watt}, {"V", SignalUnit::volt}};
const Names<LineTerminator> kTerminators = {{"LF", LineTerminator::lf},
                                            {"CR", LineTerminator::cr},
                                            {"CRLF", LineTerminator::crlf},
                                            {"LFCR", LineTerminator::lfcr}};

std::string join(const std::vector<std::string>& words, const char* separator = ", ") {
  std::string out;
  for (const auto& word : words) out += (out.empty() ? "" : separator) + word;
  return out;
}

bool valid_host_port(const std::string& endpoint) {
  try {
    split_host_port(endpoint);
    return true;
  } catch (const std::invalid_argument&) {
    return false;
  }
}

std::string unit_names(const MeterProfile& profile) {
  std::vector<std::string> names;
  for (SignalUnit unit : profile.units) names.emplace_back(to_string(unit));
  return join(names, " | ");
}

void check_link(const TomlTable& in, DetectorConfig& detector, const MeterProfile& profile) {
  switch (detector.transport) {
    case DetectorTransport::tcp:
      if (!valid_host_port(detector.endpoint))
        in.fail("endpoint", in.name() + " endpoint \"" + detector.endpoint + "\" is not host:port",
                "write it as \"127.0.0.1:5025\" (port 0 lets gonio-sim pick a free port)");
      if (in.has("baud")) in.fail("baud", "baud applies to a serial " + in.name() + " only", "remove baud");
      break;
    case DetectorTransport::serial:
      if (detector.endpoint.empty())
        in.fail("endpoint", "empty " + in.name() + " device path", "give the serial device, e.g. \"/dev/ttyUSB0\"");
      if (profile.baud > 0)
        detector.baud = static_cast<int>(in.integer("baud", profile.baud, IntRange{1, kMaxBaud}));
      else
        detector.baud = static_cast<int>(
            in.integer("baud", Required("a serial instrument needs baud, e.g. baud = 115200"), IntRange{1, kMaxBaud}));
      break;
    case DetectorTransport::usbtmc: {
      // VID:PID[:serial], VID and PID four hex digits.
      const std::string& endpoint = detector.endpoint;
      auto is_hex4 = [](std::string_view text) {
        return text.size() == 4 && std::all_of(text.begin(), text.end(), [](char c) {
                 return std::isxdigit(static_cast<unsigned char>(c)) != 0;
               });
      };
      const bool ok = endpoint.size() >= 9 && is_hex4(std::string_view(endpoint).substr(0, 4)) &&
                      endpoint[4] == ':' && is_hex4(std::string_view(endpoint).substr(5, 4)) &&
                      (endpoint.size() == 9 || (endpoint[9] == ':' && endpoint.size() > 10));
      if (!ok)
        in.fail("endpoint", "usbtmc endpoint \"" + endpoint + "\" is not VID:PID[:serial]",
                "write it as \"1313:8078\" or \"1313:8078:SERIAL\" (hex VID and PID)");
      if (in.has("baud")) in.fail("baud", "baud applies to a serial " + in.name() + " only", "remove baud");
      if (profile.usb_vendor_id) {
        const auto vendor = static_cast<std::uint16_t>(std::stoul(endpoint.substr(0, 4), nullptr, 16));
        if (vendor != *profile.usb_vendor_id) {
          char expected[8];
          std::snprintf(expected, sizeof expected, "%04x", *profile.usb_vendor_id);
          in.fail("endpoint",
                  "usbtmc endpoint \"" + endpoint + "\": vendor " + endpoint.substr(0, 4) + " is not " +
                      profile.description + "'s (" + expected + ")",
                  "check the VID:PID with lsusb, or set model to the meter that is there");
        }
      }
      break;
    }
  }
}

// The keys only some dialects use, and which.
struct DialectKey {
  const char* key;
  MeterDialect dialect;
  const char* models;  // for the refusal: who uses it
};
constexpr DialectKey kDialectKeys[] = {
    {"line_frequency", MeterDialect::keithley_picoammeter, "the keithley models"},
    {"average_sample_time", MeterDialect::thorlabs_power_meter, "thorlabs-pm100"},
};

}  // namespace

DetectorConfig read_instrument(const TomlTable& in) {
  DetectorConfig detector;
  detector.model = in.string("model", std::string(kDefaultMeterModel));
  const MeterProfile* profile = find_meter_profile(detector.model);
  if (profile == nullptr) {
    const std::string suggestion = closest_name(detector.model, meter_profile_names());
    in.fail("model", "unknown " + in.name() + " model \"" + detector.model + "\"",
            (suggestion.empty() ? "" : "did you mean \"" + suggestion + "\"? ") +
                "known models: " + join(meter_profile_names()) + " (profiles/meters/, docs/devices/)");
  }
  const std::string what = in.name() + " model " + profile->name;
  for (const DialectKey& key : kDialectKeys)
    if (in.has(key.key) && profile->dialect != key.dialect)
      in.fail(key.key, std::string(key.key) + " does not apply to " + what,
              std::string("only ") + key.models + " use it; remove it");

  detector.transport = in.choice("transport", kTransports, Required("transport = \"serial\", \"tcp\" or \"usbtmc\""));
  if (!profile->uses_transport(to_string(detector.transport)))
    in.fail("transport", what + " has no " + to_string(detector.transport) + " transport",
            "it has " + join(profile->transports, ", ") + " (" + profile->description + ")");
  detector.endpoint =
      in.string("endpoint", Required("give where the detector is: host:port, a device path or VID:PID"));
  check_link(in, detector, *profile);
  if (detector.transport == DetectorTransport::usbtmc) {
    if (in.has("terminator"))
      in.fail("terminator", "terminator applies to serial and tcp instruments", "remove it: USBTMC messages end in LF");
  } else {
    detector.terminator = in.choice("terminator", kTerminators, profile->terminator);
  }

  detector.unit = in.choice("unit", kUnits, profile->units.front());
  if (!profile->reads_in(detector.unit))
    in.fail("unit", what + " does not read in " + to_string(detector.unit), "use unit = " + unit_names(*profile));

  detector.identity = in.string("identity", profile->identity);
  if (detector.identity.rfind(profile->identity, 0) != 0) {
    std::string owner;
    for (const std::string& name : meter_profile_names()) {
      const MeterProfile* other = find_meter_profile(name);
      if (other != profile && detector.identity.rfind(other->identity, 0) == 0) owner = name;
    }
    in.fail("identity",
            "identity \"" + detector.identity + "\" is not a " + profile->name + "'s (its *IDN? starts with \"" +
                profile->identity + "\")",
            owner.empty() ? "remove identity, or give one that starts with the model's"
                          : "that is a " + owner + ": set model = \"" + owner + "\", or remove identity");
  }

  const std::string unit = to_string(detector.unit);
  if (const auto ranges = in.numbers("ranges", Count{}, Range::positive(unit))) {
    for (std::size_t i = 1; i < ranges->size(); ++i)
      if (!((*ranges)[i] > (*ranges)[i - 1]))
        in.fail_at(in.place("ranges", i), "ranges are not increasing at range " + std::to_string(i),
                   "list the full scales from the most sensitive range up");
    if (!profile->ranges.empty()) {
      // The meter's ranges are its own: a list that differs would number them wrongly.
      bool same = ranges->size() == profile->ranges.size();
      for (std::size_t i = 0; same && i < ranges->size(); ++i)
        same = std::abs((*ranges)[i] - profile->ranges[i]) <= 1e-6 * profile->ranges[i];
      if (!same) {
        std::string table;
        for (double r : profile->ranges) table += (table.empty() ? "" : ", ") + format_number(r);
        in.fail("ranges", what + " has the ranges [" + table + "] " + unit,
                "remove ranges (the model's are used) or list exactly those");
      }
    }
    detector.ranges = *ranges;
  } else if (!profile->ranges.empty()) {
    detector.ranges = profile->ranges;
  } else {
    in.missing("ranges", "list the full scale of every range in " + unit + ", most sensitive first");
  }
  if (const auto gains = in.numbers("gains", Count{}, Range::positive())) {
    if (gains->size() != detector.ranges.size())
      in.fail("gains",
              "gains has " + std::to_string(gains->size()) + " elements but ranges has " +
                  std::to_string(detector.ranges.size()),
              "give one calibrated gain per range");
    detector.gains = *gains;
  } else {
    detector.gains.assign(detector.ranges.size(), 1.0);
  }
  detector.range_settle = in.number("range_settle", profile->range_settle, Range::non_negative("seconds"));
  detector.timeout = in.number("timeout", 2.0, Range::positive("seconds"));
  if (profile->dialect == MeterDialect::keithley_picoammeter) {
    const std::int64_t hz = in.integer(
        "line_frequency",
        Required("give the mains frequency the meter integrates over, line_frequency = 50 or 60 (Hz)"));
    if (hz != 50 && hz != 60)
      in.fail("line_frequency", "line_frequency = " + std::to_string(hz) + " is not 50 or 60",
              "give the mains frequency in Hz");
    detector.line_frequency = static_cast<int>(hz);
  }
  if (profile->dialect == MeterDialect::thorlabs_power_meter)
    detector.average_sample_time = in.number("average_sample_time", profile->average_sample_time,
                                             Range{.min = 1e-5, .max = 1.0, .unit = "seconds"});
  return detector;
}

nlohmann::ordered_json instrument_json(const DetectorConfig& instrument) {
  nlohmann::ordered_json j;
  j["model"] = instrument.model;
  j["transport"] = to_string(instrument.transport);
  j["endpoint"] = instrument.endpoint;
  if (instrument.transport == DetectorTransport::serial) j["baud"] = instrument.baud;
  if (instrument.transport != DetectorTransport::usbtmc) j["terminator"] = to_string(instrument.terminator);
  j["unit"] = to_string(instrument.unit);
  j["identity"] = instrument.identity;
  j["ranges"] = instrument.ranges;
  j["gains"] = instrument.gains;
  j["range_settle"] = instrument.range_settle;
  j["timeout"] = instrument.timeout;
  if (instrument.line_frequency > 0) j["line_frequency"] = instrument.line_frequency;
  if (instrument.average_sample_time > 0) j["average_sample_time"] = instrument.average_sample_time;
  return j;
}

}  // namespace gonio::protocol::detail
