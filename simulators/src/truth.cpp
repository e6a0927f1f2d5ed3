// The simulated sample's BSDF (truth.hpp).
#include "gonio/sim/truth.hpp"

#include <algorithm>
#include <cmath>
#include <fstream>
#include <random>
#include <sstream>
#include <stdexcept>

#include "gonio/analysis/multiple_scattering.hpp"

namespace gonio::sim {
namespace {

constexpr double kDegree = analysis::kPi / 180.0;

std::string trim(std::string s) {
  const auto first = s.find_first_not_of(" \t\r");
  const auto last = s.find_last_not_of(" \t\r");
  return first == std::string::npos ? std::string() : s.substr(first, last - first + 1);
}

std::vector<std::string> split(const std::string& line, char separator) {
  std::vector<std::string> parts;
  std::stringstream in(line);
  for (std::string part; std::getline(in, part, separator);) parts.push_back(trim(part));
  if (!line.empty() && line.back() == separator) parts.emplace_back();
  return parts;
}

double number(const std::string& text, const std::string& what) {
  std::size_t used = 0;
  double value = 0;
  try {
    value = std::stod(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used == 0 || used != text.size() || !std::isfinite(value))
    throw std::invalid_argument(what + " '" + text + "' is not a number");
  return value;
}

// The walk's pose key: the pair and the cone, to a nanoradian (a settled pose repeats exactly).
std::vector<std::int64_t> pose_key(const analysis::Directions& d, double eta_i, double eta_t, double half_angle) {
  std::vector<std::int64_t> key;
  for (const double x : {d.wi.x, d.wi.y, d.wi.z, d.wo.x, d.wo.y, d.wo.z, eta_i, eta_t, half_angle})
    key.push_back(std::llround(x * 1e9));
  return key;
}

std::uint64_t mix(std::uint64_t seed, const std::vector<std::int64_t>& key) {
  std::uint64_t h = seed ^ 0x9e3779b97f4a7c15ULL;
  for (const std::int64_t k : key) {
    h ^= static_cast<std::uint64_t>(k) + 0x9e3779b97f4a7c15ULL + (h << 6) + (h >> 2);
  }
  return h;
}

}  // namespace

std::optional<std::string> TruthOptions::validate() const {
  const int kinds = (multiple_scattering ? 1 : 0) + (mixture.empty() ? 0 : 1) + (table_path.empty() ? 0 : 1);
  if (kinds > 1) return "choose one of --multiple-scattering, --sample-mixture and --sample-table";
  if (!mixture.empty()) {
    if (mixture.size() < 2) return "a mixture needs at least two components (WEIGHT:ALPHA,WEIGHT:ALPHA)";
    double total = 0;
    for (const MixtureComponent& c : mixture) {
      if (!(c.weight > 0 && c.weight <= 1)) return "each mixture weight must be in (0, 1]";
      if (!(c.alpha > 0)) return "each mixture alpha must be positive";
      total += c.weight;
    }
    if (std::abs(total - 1.0) > 1e-6)
      return "the mixture weights sum to " + std::to_string(total) + ", not 1 (make them fractions of the whole)";
  }
  if (!(batch_walks >= 1000)) return "walks per batch must be at least 1000";
  if (!(max_walks >= batch_walks)) return "the walk cap must be at least one batch";
  if (!(target_relative_error > 0 && target_relative_error < 1)) return "the walk's target error must be in (0, 1)";
  return std::nullopt;
}

const char* TruthOptions::kind() const {
  if (multiple_scattering) return "multiple-scattering";
  if (!mixture.empty()) return "mixture";
  if (!table_path.empty()) return "table";
  return "single";
}

std::vector<MixtureComponent> parse_mixture(const std::string& text) {
  std::vector<MixtureComponent> out;
  for (const std::string& part : split(text, ',')) {
    const auto colon = part.find(':');
    if (colon == std::string::npos)
      throw std::invalid_argument("mixture component '" + part + "' is not WEIGHT:ALPHA (e.g. 0.7:0.2,0.3:0.8)");
    out.push_back({number(trim(part.substr(0, colon)), "mixture weight"),
                   number(trim(part.substr(colon + 1)), "mixture alpha")});
  }
  return out;
}

BsdfTable BsdfTable::load(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot be read (check the path; a CSV from `gonioctl export RUN --format csv`)");
  BsdfTable table;
  std::vector<std::string> columns;
  std::map<std::string, std::size_t> column;
  struct Row {
    double theta_i, theta_o, bsdf;
    analysis::Lobe side;
  };
  std::vector<Row> rows;
  int line_number = 0;
  auto fail = [&](const std::string& what) {
    throw std::runtime_error(path + ":" + std::to_string(line_number) + ": " + what);
  };
  for (std::string line; std::getline(in, line);) {
    ++line_number;
    if (!line.empty() && line.back() == '\r') line.pop_back();
    if (line.empty()) continue;
    if (line[0] == '#') {
      const auto colon = line.find(':');
      if (colon == std::string::npos) continue;
      const std::string key = trim(line.substr(1, colon - 1)), value = trim(line.substr(colon + 1));
      if (key == "lit_from") {
        const auto medium = analysis::parse_medium(value);
        if (!medium) fail("lit_from '" + value + "' is not air or glass");
        table.lit_from_ = *medium;
      } else if (key == "btdf_convention") {
        const auto convention = analysis::parse_btdf_convention(value);
        if (!convention) fail("btdf_convention '" + value + "' is not incident or transmitted");
        table.convention_ = *convention;
      }
      continue;
    }
    if (columns.empty()) {
      columns = split(line, ',');
      for (std::size_t k = 0; k < columns.size(); ++k) column[columns[k]] = k;
      for (const char* needed : {"theta_i", "theta_o", "side", "bsdf"})
        if (!column.count(needed))
          fail(std::string("no column '") + needed + "' (the column line of a gonioctl CSV export)");
      continue;
    }
    const std::vector<std::string> cells = split(line, ',');
    if (cells.size() != columns.size())
      fail(std::to_string(cells.size()) + " cells where the column line has " + std::to_string(columns.size()));
    try {
      if (column.count("masked") && cells[column["masked"]] == "1") continue;
      if (column.count("phi_o") && std::abs(number(cells[column["phi_o"]], "phi_o")) > 1e-9) continue;  // in plane only
      const auto side = analysis::parse_lobe(cells[column["side"]]);
      if (!side) fail("side '" + cells[column["side"]] + "' is not reflection or transmission");
      rows.push_back({number(cells[column["theta_i"]], "theta_i") * kDegree,
                      number(cells[column["theta_o"]], "theta_o") * kDegree, number(cells[column["bsdf"]], "bsdf"),
                      *side});
    } catch (const std::invalid_argument& e) {
      fail(e.what());
    }
  }
  if (rows.empty()) throw std::runtime_error(path + ": no in-plane, unmasked sample rows (a CSV export of a run with samples)");
  for (const Row& r : rows) {
    Curve& curve = (r.side == analysis::Lobe::reflection ? table.reflection_ : table.transmission_)[r.theta_i];
    curve.theta_o.push_back(r.theta_o);
    curve.bsdf.push_back(r.bsdf);
  }
  for (auto* curves : {&table.reflection_, &table.transmission_}) {
    for (auto& [theta_i, curve] : *curves) {
      std::vector<std::size_t> order(curve.theta_o.size());
      for (std::size_t k = 0; k < order.size(); ++k) order[k] = k;
      std::sort(order.begin(), order.end(), [&](std::size_t a, std::size_t b) { return curve.theta_o[a] < curve.theta_o[b]; });
      Curve sorted;
      for (const std::size_t k : order) {
        // A direction measured twice (a repeat) counts once, as the mean of both.
        if (!sorted.theta_o.empty() && sorted.theta_o.back() == curve.theta_o[k]) {
          sorted.bsdf.back() = 0.5 * (sorted.bsdf.back() + curve.bsdf[k]);
          continue;
        }
        sorted.theta_o.push_back(curve.theta_o[k]);
        sorted.bsdf.push_back(curve.bsdf[k]);
      }
      curve = std::move(sorted);
    }
  }
  table.rows_ = rows.size();
  return table;
}

std::optional<double> BsdfTable::along(const std::map<double, Curve>& curves, double theta_i, double theta_o) const {
  auto at = [&](const Curve& c) -> std::optional<double> {
    if (c.theta_o.size() < 2 || theta_o < c.theta_o.front() || theta_o > c.theta_o.back()) {
      if (c.theta_o.size() == 1 && std::abs(c.theta_o.front() - theta_o) < 1e-9) return c.bsdf.front();
      return std::nullopt;
    }
    const auto upper = std::lower_bound(c.theta_o.begin(), c.theta_o.end(), theta_o);
    const std::size_t k = static_cast<std::size_t>(upper - c.theta_o.begin());
    if (k == 0) return c.bsdf[0];
    const double t = (theta_o - c.theta_o[k - 1]) / (c.theta_o[k] - c.theta_o[k - 1]);
    return c.bsdf[k - 1] + t * (c.bsdf[k] - c.bsdf[k - 1]);
  };
  if (curves.empty()) return std::nullopt;
  constexpr double kSame = 1e-9;
  const auto upper = curves.lower_bound(theta_i - kSame);
  if (upper != curves.end() && std::abs(upper->first - theta_i) <= kSame) return at(upper->second);
  if (upper == curves.end() || upper == curves.begin()) return std::nullopt;
  const auto lower = std::prev(upper);
  const auto a = at(lower->second), b = at(upper->second);
  if (!a || !b) return std::nullopt;
  const double t = (theta_i - lower->first) / (upper->first - lower->first);
  return *a + t * (*b - *a);
}

std::optional<double> BsdfTable::lookup(analysis::Lobe side, double theta_i, double theta_o) const {
  const auto& curves = side == analysis::Lobe::reflection ? reflection_ : transmission_;
  if (const auto v = along(curves, theta_i, theta_o)) return v;
  return along(curves, -theta_i, -theta_o);  // the mirror image through the normal
}

SampleTruth::SampleTruth(const analysis::Microfacet<double>& model, TruthOptions options,
                         const analysis::RigOptics& rig)
    : model_(model), options_(std::move(options)), rig_(rig) {
  if (const auto problem = options_.validate()) throw std::invalid_argument("sample truth: " + *problem);
  if (!options_.table_path.empty()) {
    table_ = BsdfTable::load(options_.table_path);
    if (table_->btdf_convention() != rig_.btdf_convention)
      throw std::invalid_argument(options_.table_path + ": its btdf_convention is not the rig's ([sample] btdf_convention): "
                               "export the table from a rig with the same convention");
  }
}

double SampleTruth::walk_average(const analysis::Directions& d, double eta_i, double eta_t,
                                 const analysis::ApertureOptions& aperture) const {
  const auto key = pose_key(d, eta_i, eta_t, aperture.detector_half_angle);
  {
    const std::lock_guard lock(mutex_);
    if (const auto it = poses_.find(key); it != poses_.end()) return it->second.value;
  }
  // The single-scattering part: the height-correlated form through the analytic model's cubature
  // rule (the rule follows the lobe; G2 / G1 G1 varies slowly across a cone).
  const analysis::ApertureRule rule = analysis::make_aperture_rule(model_, d.wi, d.wo, eta_i, eta_t, aperture);
  double single = 0;
  for (std::size_t k = 0; k < rule.weights.size(); ++k)
    single += rule.weights[k] * analysis::bsdf_height_correlated(model_, rule.wi_nodes[k], rule.wo_nodes[k], eta_i, eta_t);
  // The higher orders: batches of walks until the error is on target. Each batch's estimate is
  // independent, so the mean of n batches has sigma sqrt(sum sigma_k^2) / n.
  std::mt19937_64 rng(mix(options_.seed, key));
  analysis::WalkOptions walk;
  walk.walks = options_.batch_walks;
  const std::vector<analysis::DetectorCone> cones{{d.wo, aperture.detector_half_angle}};
  double sum = 0, variance = 0;
  std::int64_t batches = 0, walks = 0;
  double value = single, sigma = 0;
  while (walks < options_.max_walks) {
    const analysis::WalkResult r = analysis::random_walk(model_, d.wi, eta_i, eta_t, cones, walk, rng);
    sum += r.cones.front().next_event_multiple.value;
    variance += r.cones.front().next_event_multiple.sigma * r.cones.front().next_event_multiple.sigma;
    ++batches;
    walks += walk.walks;
    const double n = static_cast<double>(batches);
    value = single + sum / n;
    sigma = std::sqrt(variance) / n;
    if (sigma <= options_.target_relative_error * std::abs(value)) break;
  }
  const std::lock_guard lock(mutex_);
  poses_[key] = {value, sigma, walks};
  total_walks_ += walks;
  const double relative = value != 0 ? sigma / std::abs(value) : 0.0;
  if (relative > options_.target_relative_error) ++over_target_;
  max_relative_error_ = std::max(max_relative_error_, relative);
  return value;
}

double SampleTruth::radiometric_average(const analysis::Directions& d, double eta_i, double eta_t,
                                        const analysis::ApertureOptions& aperture) const {
  if (options_.multiple_scattering) return walk_average(d, eta_i, eta_t, aperture);
  if (!options_.mixture.empty()) {
    double sum = 0;
    for (const MixtureComponent& c : options_.mixture) {
      analysis::Microfacet<double> part = model_;
      part.alpha = c.alpha;
      sum += c.weight * analysis::aperture_average(part, d.wi, d.wo, eta_i, eta_t, aperture).value;
    }
    return sum;
  }
  return analysis::aperture_average(model_, d.wi, d.wo, eta_i, eta_t, aperture).value;
}

double SampleTruth::stored_average(const analysis::Directions& d, double eta_i, double eta_t,
                                   const analysis::ApertureOptions& aperture) const {
  const analysis::ScatterCase scatter = analysis::scatter_case(d);
  if (table_) {
    const analysis::MeasurementPoint p = analysis::point_from_directions(d);
    const auto value = p.lit_from == table_->lit_from() && std::abs(p.phi_o) < 1e-9
                           ? table_->lookup(p.lobe, p.theta_i, p.theta_o)
                           : std::nullopt;
    if (value) return *value;
    const std::lock_guard lock(mutex_);
    ++outside_;
    return 0.0;
  }
  return analysis::to_stored_convention(radiometric_average(d, eta_i, eta_t, aperture), rig_, scatter.lit_from,
                                        scatter.lobe);
}

nlohmann::json SampleTruth::report() const {
  nlohmann::json j;
  j["kind"] = options_.kind();
  const std::lock_guard lock(mutex_);
  if (options_.multiple_scattering) {
    j["poses"] = poses_.size();
    j["walks"] = total_walks_;
    j["target_relative_error"] = options_.target_relative_error;
    j["max_relative_error"] = max_relative_error_;
    j["poses_over_target"] = over_target_;
  }
  if (!options_.mixture.empty()) {
    j["components"] = nlohmann::json::array();
    for (const MixtureComponent& c : options_.mixture) j["components"].push_back({{"weight", c.weight}, {"alpha", c.alpha}});
  }
  if (table_) {
    j["table"] = options_.table_path;
    j["rows"] = table_->rows();
    j["outside"] = outside_;
  }
  return j;
}

}  // namespace gonio::sim
