#include "gonio/sim/faults.hpp"

#include <algorithm>
#include <stdexcept>
#include <utility>

namespace gonio::sim {
namespace {

struct KindName {
  FaultKind kind;
  const char* name;
};
constexpr KindName kind_names[] = {
    {FaultKind::modbus_timeout, "modbus.timeout"},
    {FaultKind::modbus_crc, "modbus.crc"},
    {FaultKind::modbus_exception, "modbus.exception"},
    {FaultKind::modbus_drop, "modbus.drop"},
    {FaultKind::modbus_lost_reply, "modbus.lost_reply"},
    {FaultKind::axis_reboot, "axis.reboot"},
    {FaultKind::axis_stall, "axis.stall"},
    {FaultKind::axis_limit, "axis.limit"},
    {FaultKind::axis_alarm, "axis.alarm"},
    {FaultKind::detector_disconnect, "detector.disconnect"},
    {FaultKind::detector_garble, "detector.garble"},
    {FaultKind::detector_truncate, "detector.truncate"},
    {FaultKind::detector_saturate, "detector.saturate"},
    {FaultKind::detector_zero_lost, "detector.zero_lost"},
    {FaultKind::detector_power_cycle, "detector.power_cycle"},
    {FaultKind::source_drift, "source.drift"},
};

std::string all_kind_names() {
  std::string out;
  for (const auto& entry : kind_names) {
    if (!out.empty()) out += ", ";
    out += entry.name;
  }
  return out;
}

// splitmix64: a stateless, well-mixed hash, so a draw depends only on what it is drawn for.
std::uint64_t mix(std::uint64_t x) {
  x += 0x9e3779b97f4a7c15ULL;
  x = (x ^ (x >> 30)) * 0xbf58476d1ce4e5b9ULL;
  x = (x ^ (x >> 27)) * 0x94d049bb133111ebULL;
  return x ^ (x >> 31);
}

double uniform01(std::uint64_t seed, std::size_t fault, int unit, std::int64_t event) {
  std::uint64_t h = mix(seed);
  h = mix(h ^ static_cast<std::uint64_t>(fault));
  h = mix(h ^ static_cast<std::uint64_t>(static_cast<std::int64_t>(unit)));
  h = mix(h ^ static_cast<std::uint64_t>(event));
  return static_cast<double>(h >> 11) * 0x1.0p-53;  // 53 random bits: [0, 1)
}

bool unit_applies(FaultKind kind) {
  const FaultSite site = site_of(kind);
  return site == FaultSite::modbus || site == FaultSite::axis;
}

const std::vector<std::string> kFaultKeys = {"kind", "unit", "after", "count", "probability", "code", "duration", "rate",
                                             "alarm"};
constexpr std::int64_t kMaxEvent = std::int64_t{1} << 53;  // events are counted exactly in a double too

Fault parse_fault(const protocol::TomlTable& in) {
  protocol::Names<FaultKind> kinds;
  for (const auto& entry : kind_names) kinds.emplace_back(entry.name, entry.kind);
  Fault fault;
  fault.kind = in.choice("kind", kinds, protocol::Required("give the fault's kind, one of " + all_kind_names()));
  // Keys of one kind only: refused on another, where they would be silently meaningless.
  const std::pair<const char*, std::vector<FaultKind>> kind_keys[] = {
      {"code", {FaultKind::modbus_exception}},
      {"duration", {FaultKind::detector_disconnect, FaultKind::detector_power_cycle}},
      {"rate", {FaultKind::source_drift}},
      {"alarm", {FaultKind::axis_alarm}}};
  for (const auto& [key, wanted] : kind_keys)
    if (in.has(key) && std::find(wanted.begin(), wanted.end(), fault.kind) == wanted.end()) {
      std::string owners;
      for (FaultKind k : wanted) owners += (owners.empty() ? "" : " and ") + std::string(to_string(k));
      in.fail(key, std::string("key ") + key + " does not apply to " + to_string(fault.kind),
              "only to " + owners + "; remove it");
    }
  if (const auto unit = in.integer("unit", protocol::IntRange{0, 247})) fault.unit = static_cast<int>(*unit);
  const bool has_after = in.has("after"), has_count = in.has("count");
  fault.after = in.integer("after", fault.after, protocol::IntRange{0, kMaxEvent});
  fault.count = in.integer("count", fault.count, protocol::IntRange{1, kMaxEvent});
  const auto probability =
      in.number("probability", protocol::Range{.min = 0, .min_open = true, .max = 1, .unit = "(a chance per event)"});
  if (probability) fault.probability = *probability;
  fault.code = static_cast<int>(in.integer("code", fault.code, protocol::IntRange{1, 255}));
  fault.duration = in.number("duration", fault.duration, protocol::Range::positive("rig seconds"));
  const auto rate = in.number("rate");
  if (rate) fault.rate = *rate;
  if (probability && (has_after || has_count))
    in.fail("probability replaces after/count", "give one or the other");
  if (fault.kind == FaultKind::source_drift) {
    if (!rate) in.missing("rate", "source.drift needs a rate (fraction per rig hour)");
    if (has_after || has_count || probability || fault.unit)
      in.fail("source.drift takes only a rate", "remove unit, after, count and probability");
  }
  if (fault.kind == FaultKind::axis_alarm) {
    // Which alarms exist is the axis's profile's: gonio-sim checks the name against it.
    fault.alarm = in.string("alarm", protocol::Required("axis.alarm needs the alarm it raises, e.g. alarm = \"over_current\" "
                                                        "(a key of the profile's [alarm_bits])"));
  }
  if (!unit_applies(fault.kind)) fault.unit.reset();  // detector kinds: the unit is ignored
  return fault;
}

}  // namespace

FaultSite site_of(FaultKind kind) {
  switch (kind) {
    case FaultKind::modbus_timeout:
    case FaultKind::modbus_crc:
    case FaultKind::modbus_exception:
    case FaultKind::modbus_drop:
    case FaultKind::modbus_lost_reply:
      return FaultSite::modbus;
    case FaultKind::axis_reboot:
    case FaultKind::axis_stall:
    case FaultKind::axis_limit:
    case FaultKind::axis_alarm:
      return FaultSite::axis;
    case FaultKind::detector_disconnect:
    case FaultKind::detector_garble:
    case FaultKind::detector_truncate:
    case FaultKind::detector_saturate:
    case FaultKind::detector_zero_lost:
    case FaultKind::detector_power_cycle:
      return FaultSite::detector;
    case FaultKind::source_drift:
      return FaultSite::source;
  }
  return FaultSite::source;
}

std::optional<FaultKind> fault_kind_from_string(const std::string& name) {
  for (const auto& entry : kind_names)
    if (name == entry.name) return entry.kind;
  return std::nullopt;
}

const char* to_string(FaultKind kind) {
  for (const auto& entry : kind_names)
    if (entry.kind == kind) return entry.name;
  return "?";
}

FaultScript::FaultScript(std::vector<Fault> faults, std::uint64_t seed)
    : faults_(std::move(faults)), fired_(faults_.size(), 0), seed_(seed) {}

FaultScript::FaultScript(FaultScript&& other) noexcept
    : faults_(std::move(other.faults_)),
      fired_(std::move(other.fired_)),
      counters_(std::move(other.counters_)),
      seed_(other.seed_) {}

FaultScript& FaultScript::operator=(FaultScript&& other) noexcept {
  if (this != &other) {
    std::scoped_lock lock(mutex_, other.mutex_);
    faults_ = std::move(other.faults_);
    fired_ = std::move(other.fired_);
    counters_ = std::move(other.counters_);
    seed_ = other.seed_;
  }
  return *this;
}

FaultScript FaultScript::load(const std::string& path, std::uint64_t seed) {
  std::string text;
  try {
    text = protocol::read_toml_file(path, "fault script");
  } catch (const protocol::TomlError& error) {
    throw FaultScriptError(error);
  }
  return parse(text, path, seed);
}

FaultScript FaultScript::parse(const std::string& text, const std::string& source_name,
                               std::uint64_t seed) {
  std::vector<Fault> faults;
  try {
    const protocol::TomlTable root = protocol::parse_toml(text, source_name);
    root.refuse_unknown_keys({"fault"});
    for (const protocol::TomlTable& table : root.tables("fault", kFaultKeys)) faults.push_back(parse_fault(table));
  } catch (const protocol::TomlError& error) {
    throw FaultScriptError(error);
  }
  return FaultScript(std::move(faults), seed);
}

std::int64_t FaultScript::next_count(FaultSite site, int unit) {
  return ++counters_[{static_cast<int>(site), unit}];
}

std::optional<Fault> FaultScript::on_event(FaultSite site, int unit) {
  std::lock_guard lock(mutex_);
  if (faults_.empty()) return std::nullopt;
  const std::int64_t n_all = next_count(site, -1);
  const std::int64_t n_unit = unit == -1 ? n_all : next_count(site, unit);
  std::optional<Fault> fired;
  for (std::size_t i = 0; i < faults_.size(); ++i) {
    const Fault& fault = faults_[i];
    if (site_of(fault.kind) != site || fault.kind == FaultKind::source_drift) continue;
    const bool per_unit = fault.unit.has_value();
    if (per_unit && *fault.unit != unit) continue;
    const std::int64_t n = per_unit ? n_unit : n_all;
    bool fire;
    if (fault.probability > 0.0)
      fire = uniform01(seed_, i, per_unit ? unit : -1, n) < fault.probability;
    else
      fire = n > fault.after && n <= fault.after + fault.count;
    if (fire && !fired) {  // the first matching fault in file order wins the event
      ++fired_[i];
      fired = fault;
    }
  }
  return fired;
}

std::map<std::string, std::int64_t> FaultScript::event_counts() const {
  std::lock_guard lock(mutex_);
  static constexpr const char* kSites[] = {"modbus", "axis", "detector", "source"};
  std::map<std::string, std::int64_t> out;
  for (const auto& [key, n] : counters_) {
    const std::string site = kSites[key.first];
    out[key.second < 0 ? site : site + "." + std::to_string(key.second)] = n;
  }
  return out;
}

std::vector<std::int64_t> FaultScript::fired() const {
  std::lock_guard lock(mutex_);
  return fired_;
}

double FaultScript::source_drift_rate() const {
  std::lock_guard lock(mutex_);
  double rate = 0.0;
  for (const Fault& fault : faults_)
    if (fault.kind == FaultKind::source_drift) rate += fault.rate;
  return rate;
}

}  // namespace gonio::sim
