// The simulated instrument's host (detector.hpp): input noise, faults, error queue, the command
// line split into commands, and the model's twin (twin.hpp) that answers them.
#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstdio>
#include <stdexcept>

#include "gonio/sim/detector.hpp"
#include "twin.hpp"

namespace gonio::sim {
namespace {

constexpr double elementary_charge = 1.602176634e-19;  // coulombs
constexpr double min_integration = 1e-6;                // seconds
constexpr double max_integration = 100.0;               // seconds
constexpr std::size_t max_errors = 16;                  // SCPI error queue depth

}  // namespace

namespace detail {

std::string upper(std::string text) {
  for (char& c : text) c = static_cast<char>(std::toupper(static_cast<unsigned char>(c)));
  return text;
}

std::string trim(const std::string& text) {
  const auto first = text.find_first_not_of(" \t\r\n");
  if (first == std::string::npos) return "";
  const auto last = text.find_last_not_of(" \t\r\n");
  return text.substr(first, last - first + 1);
}

// Strict number parse for command arguments: the whole argument must be the number.
bool parse_number(const std::string& text, double& out) {
  if (text.empty()) return false;
  std::size_t used = 0;
  try {
    out = std::stod(text, &used);
  } catch (const std::exception&) {
    return false;
  }
  return used == text.size() && std::isfinite(out);
}

std::optional<bool> parse_bool(const std::string& text) {
  const std::string value = upper(text);
  if (value == "ON" || value == "1") return true;
  if (value == "OFF" || value == "0") return false;
  return std::nullopt;
}

}  // namespace detail

std::optional<std::string> SimDetectorConfig::validate() const {
  if (full_scale.empty()) return "full_scale needs at least one range";
  for (std::size_t i = 0; i < full_scale.size(); ++i) {
    if (!(full_scale[i] > 0)) return "full_scale[" + std::to_string(i) + "] must be positive";
    if (i > 0 && !(full_scale[i] > full_scale[i - 1]))
      return "full_scale must be increasing (range 0 is the most sensitive)";
  }
  if (!gains.empty() && gains.size() != full_scale.size())
    return "gains must have one entry per range (" + std::to_string(full_scale.size()) + ")";
  for (double gain : gains)
    if (!(gain > 0)) return "gains must be positive";
  if (!(range_settle >= 0)) return "range_settle must be >= 0";
  if (!(dark_current >= 0) || !(read_noise >= 0) || !(relative_noise >= 0))
    return "dark_current, read_noise and relative_noise must be >= 0";
  if (adc_bits < 4 || adc_bits > 40) return "adc_bits must be in [4, 40]";
  if (!(default_integration >= min_integration && default_integration <= max_integration))
    return "default_integration must be in [1e-6, 100] s";
  if (terminator.empty()) return "terminator is empty";
  if (line_frequency != 50 && line_frequency != 60) return "line_frequency must be 50 or 60";
  if (!(average_sample_time > 0) || average_max_count < 1) return "averaging must be positive";
  if (!(wavelength_min < wavelength_max)) return "wavelength_min must be below wavelength_max";
  return std::nullopt;
}

SimDetector::SimDetector(SimDetectorConfig config, const VirtualClock& clock, FaultScript& faults,
                         std::function<double()> true_current,
                         std::function<bool()> shutter_closed, std::uint64_t seed)
    : config_(std::move(config)),
      clock_(clock),
      faults_(faults),
      true_current_(std::move(true_current)),
      shutter_closed_(std::move(shutter_closed)),
      rng_(seed) {
  if (const auto problem = config_.validate())
    throw std::invalid_argument("simulated detector config: " + *problem);
  if (config_.gains.empty()) config_.gains.assign(config_.full_scale.size(), 1.0);
  if (!true_current_) true_current_ = [] { return 0.0; };
  switch (config_.dialect) {
    case SimDialect::gonio_scpi: twin_ = detail::make_pd300_twin(*this); break;
    case SimDialect::keithley: twin_ = detail::make_keithley_twin(*this); break;
    case SimDialect::thorlabs: twin_ = detail::make_thorlabs_twin(*this); break;
  }
  twin_->power_on();
}

SimDetector::~SimDetector() = default;

void SimDetector::push_error(int code, const std::string& text) {
  if (errors_.size() < max_errors) errors_.emplace_back(code, text);
}

std::string SimDetector::pop_error() {
  if (errors_.empty()) return "0,\"No error\"";
  auto [code, text] = errors_.front();
  errors_.erase(errors_.begin());
  return std::to_string(code) + ",\"" + text + "\"";
}

bool SimDetector::take_saturation() {
  if (saturate_pending_ <= 0) return false;
  --saturate_pending_;
  return true;
}

double SimDetector::input(bool blocked, double integration) {
  std::normal_distribution<double> normal(0.0, 1.0);
  blocked = blocked || (shutter_closed_ && shutter_closed_());
  double signal = blocked ? 0.0 : std::max(0.0, true_current_());
  signal *= 1.0 + config_.relative_noise * normal(rng_);
  const double mean = std::max(0.0, signal) + config_.dark_current;
  double value = mean;
  if (config_.shot_noise && config_.shot_noise_amperes) {
    // sigma = sqrt(2 q I B) with B = 1/(2 t): sqrt(q I / t).
    value += std::sqrt(elementary_charge * mean / std::max(integration, min_integration)) * normal(rng_);
  }
  value += config_.read_noise * normal(rng_);
  return value;
}

SimReply SimDetector::respond(const std::string& command_line) {
  const std::string line = detail::trim(command_line);
  if (line.empty()) return {};
  std::lock_guard<std::mutex> lock(mutex_);
  // A power-cycled meter is quiet until it has booted: what it is sent meanwhile is lost.
  if (clock_.now() < quiet_until_) return {};

  // Commands joined by ';' run in order; the replies of the queries among them are joined by ';'.
  std::vector<std::string> replies;
  std::optional<Fault> fault;
  bool any_query = false;
  std::size_t start = 0;
  while (start <= line.size()) {
    const std::size_t end = std::min(line.find(';', start), line.size());
    const std::string one = detail::trim(line.substr(start, end - start));
    start = end + 1;
    if (one.empty()) continue;
    const auto space = one.find_first_of(" \t");
    std::string header = one.substr(0, space);
    const std::string argument = space == std::string::npos ? "" : detail::trim(one.substr(space + 1));
    const bool query = header.back() == '?';
    if (query) header.pop_back();
    if (query) {
      any_query = true;
      ++queries_;
      std::optional<Fault> fired = faults_.on_event(FaultSite::detector, -1);
      if (fired && fired->kind == FaultKind::detector_disconnect)
        return {SimReply::Action::disconnect, "", std::max(0.0, fired->duration)};
      if (fired && fired->kind == FaultKind::detector_power_cycle) {
        // Power lost: nothing is answered, the settings go, and it boots for `duration`.
        ++power_cycles_;
        quiet_until_ = clock_.now() + std::max(0.0, fired->duration);
        errors_.clear();
        saturate_pending_ = 0;
        twin_->power_on();
        return {SimReply::Action::power_cycle, "", std::max(0.0, fired->duration)};
      }
      if (fired && fired->kind == FaultKind::detector_saturate) ++saturate_pending_;
      if (fired && fired->kind == FaultKind::detector_zero_lost) twin_->lose_zero();
      if (fired && !fault) fault = fired;
    }
    bool has_reply = false;
    std::string text = twin_->command(header, argument, query, has_reply);
    if (has_reply) replies.push_back(std::move(text));
  }
  if (any_query) last_reply_ = clock_.now();
  if (replies.empty()) return {};
  std::string joined;
  for (const std::string& reply : replies) joined += (joined.empty() ? "" : ";") + reply;
  SimReply reply{SimReply::Action::send, std::move(joined), 0.0};
  if (fault && fault->kind == FaultKind::detector_garble) {
    // Corrupt every third byte and add a control byte, so no strict parser can accept it.
    std::uniform_int_distribution<int> junk(0x21, 0x7e);
    for (std::size_t i = 0; i < reply.text.size(); i += 3) reply.text[i] = static_cast<char>(junk(rng_));
    reply.text.insert(reply.text.size() / 2, 1, '\x01');
  } else if (fault && fault->kind == FaultKind::detector_truncate) {
    reply.action = SimReply::Action::send_truncated;
    reply.text.resize(reply.text.size() / 2);
  }
  return reply;
}

std::string SimDetector::handle(const std::string& command_line) {
  SimReply reply = respond(command_line);
  return reply.action == SimReply::Action::none ? "" : reply.text;
}

}  // namespace gonio::sim
