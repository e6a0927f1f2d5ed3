#include "gonio/sim/faults.hpp"

#include <cmath>
#include <fstream>
#include <sstream>
#include <stdexcept>
#include <toml++/toml.h>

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
    {FaultKind::axis_reboot, "axis.reboot"},
    {FaultKind::axis_stall, "axis.stall"},
    {FaultKind::axis_limit, "axis.limit"},
    {FaultKind::detector_disconnect, "detector.disconnect"},
    {FaultKind::detector_garble, "detector.garble"},
    {FaultKind::detector_truncate, "detector.truncate"},
    {FaultKind::detector_saturate, "detector.saturate"},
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

[[noreturn]] void fail(const std::string& source, const toml::source_region& where,
                       const std::string& what) {
  std::ostringstream out;
  out << source << ":" << where.begin.line << ": " << what;
  throw std::runtime_error(out.str());
}

bool unit_applies(FaultKind kind) {
  const FaultSite site = site_of(kind);
  return site == FaultSite::modbus || site == FaultSite::axis;
}

Fault parse_fault(const toml::table& table, const std::string& source) {
  Fault fault;
  const toml::node* kind_node = table.get("kind");
  if (!kind_node) fail(source, table.source(), "[[fault]] needs a kind (one of " + all_kind_names() + ")");
  const auto kind_text = kind_node->value<std::string>();
  if (!kind_text) fail(source, kind_node->source(), "kind must be a string");
  const auto kind = fault_kind_from_string(*kind_text);
  if (!kind)
    fail(source, kind_node->source(),
         "unknown fault kind \"" + *kind_text + "\" (known: " + all_kind_names() + ")");
  fault.kind = *kind;

  bool has_after = false, has_count = false, has_probability = false, has_rate = false;
  for (const auto& [key, node] : table) {
    const std::string name(key.str());
    const toml::source_region& where = node.source();
    auto integer = [&](std::int64_t min, std::int64_t max) {
      const auto v = node.value<std::int64_t>();
      if (!v || !node.is_integer())
        fail(source, where, name + " must be an integer");
      if (*v < min || *v > max)
        fail(source, where, name + " = " + std::to_string(*v) + " is out of range [" +
                                std::to_string(min) + ", " + std::to_string(max) + "]");
      return *v;
    };
    auto real = [&]() {
      const auto v = node.value<double>();  // integers convert too
      if (!v || !(node.is_floating_point() || node.is_integer()) || !std::isfinite(*v))
        fail(source, where, name + " must be a finite number");
      return *v;
    };
    auto only_for = [&](FaultKind wanted) {
      if (fault.kind != wanted)
        fail(source, key.source(), "key " + name + " does not apply to " + to_string(fault.kind) +
                                       " (only to " + to_string(wanted) + ")");
    };
    if (name == "kind") {
      continue;
    } else if (name == "unit") {
      fault.unit = static_cast<int>(integer(0, 247));
    } else if (name == "after") {
      fault.after = integer(0, std::int64_t{1} << 53);
      has_after = true;
    } else if (name == "count") {
      fault.count = integer(1, std::int64_t{1} << 53);
      has_count = true;
    } else if (name == "probability") {
      fault.probability = real();
      if (!(fault.probability > 0.0 && fault.probability <= 1.0))
        fail(source, where, "probability must be in (0, 1]");
      has_probability = true;
    } else if (name == "code") {
      only_for(FaultKind::modbus_exception);
      fault.code = static_cast<int>(integer(1, 255));
    } else if (name == "duration") {
      only_for(FaultKind::detector_disconnect);
      fault.duration = real();
      if (!(fault.duration > 0.0)) fail(source, where, "duration must be > 0 rig seconds");
    } else if (name == "rate") {
      only_for(FaultKind::source_drift);
      fault.rate = real();
      has_rate = true;
    } else {
      fail(source, key.source(),
           "unknown key " + name +
               " in [[fault]] (known: kind, unit, after, count, probability, code, duration, rate)");
    }
  }
  if (has_probability && (has_after || has_count))
    fail(source, table.source(), "probability replaces after/count: give one or the other");
  if (fault.kind == FaultKind::source_drift) {
    if (!has_rate) fail(source, table.source(), "source.drift needs a rate (fraction per rig hour)");
    if (has_after || has_count || has_probability || fault.unit)
      fail(source, table.source(), "source.drift takes only a rate");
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
      return FaultSite::modbus;
    case FaultKind::axis_reboot:
    case FaultKind::axis_stall:
    case FaultKind::axis_limit:
      return FaultSite::axis;
    case FaultKind::detector_disconnect:
    case FaultKind::detector_garble:
    case FaultKind::detector_truncate:
    case FaultKind::detector_saturate:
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
  std::ifstream in(path);
  if (!in) throw std::runtime_error("cannot open fault script " + path);
  std::ostringstream text;
  text << in.rdbuf();
  return parse(text.str(), path, seed);
}

FaultScript FaultScript::parse(const std::string& text, const std::string& source_name,
                               std::uint64_t seed) {
  toml::table root;
  try {
    root = toml::parse(text, source_name);
  } catch (const toml::parse_error& error) {
    std::ostringstream out;
    out << source_name << ":" << error.source().begin.line << ": " << error.description();
    throw std::runtime_error(out.str());
  }
  std::vector<Fault> faults;
  for (const auto& [key, node] : root) {
    if (key.str() != "fault")
      fail(source_name, key.source(),
           "unknown top-level key " + std::string(key.str()) + " (a fault script holds [[fault]] tables)");
    const toml::array* array = node.as_array();
    if (!array || !array->is_array_of_tables())
      fail(source_name, node.source(), "fault must be an array of tables: write [[fault]]");
    for (const toml::node& element : *array)
      faults.push_back(parse_fault(*element.as_table(), source_name));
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
