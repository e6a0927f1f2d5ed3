#include "gonio/daemon/fit_input.hpp"

#include "gonio/daemon/rig_model.hpp"

#include <cmath>
#include <map>
#include <set>
#include <stdexcept>

#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/reduction.hpp"

namespace gonio::daemon {
namespace {

namespace ga = gonio::analysis;
namespace gp = gonio::protocol;
using nlohmann::json;

[[noreturn]] void refuse(const std::string& field, const std::string& what) {
  throw std::invalid_argument("fit settings: '" + field + "' " + what);
}

const char* name_of(ga::Side s) { return s == ga::Side::reflection ? "reflection" : "transmission"; }
const char* name_of(ga::LossKind k) {
  return k == ga::LossKind::none ? "none" : k == ga::LossKind::huber ? "huber" : "cauchy";
}
const char* name_of(ga::NonPositivePolicy p) { return p == ga::NonPositivePolicy::drop ? "drop" : "floor"; }
const char* name_of(ga::ApertureModel m) { return m == ga::ApertureModel::point ? "point" : "averaged"; }
const char* name_of(ga::FitOptions::TrustRegion t) {
  return t == ga::FitOptions::TrustRegion::levenberg_marquardt ? "levenberg_marquardt" : "dogleg";
}
const char* name_of(ga::FitOptions::Selection s) {
  return s == ga::FitOptions::Selection::all ? "all" : "incidence";
}

ga::Distribution distribution_from(const json& v, const std::string& field) {
  if (!v.is_string()) refuse(field, "must be a model name: ggx, beckmann or phong");
  const std::string s = v.get<std::string>();
  if (s == "ggx") return ga::Distribution::ggx;
  if (s == "beckmann") return ga::Distribution::beckmann;
  if (s == "phong") return ga::Distribution::phong;
  refuse(field, "names an unknown model '" + s + "': use ggx, beckmann or phong");
}

// Reads a field of a known kind into `out`, refusing a wrong type with the field's name.
struct Reader {
  const json& j;
  std::set<std::string> seen;

  const json* find(const std::string& key) {
    seen.insert(key);
    auto it = j.find(key);
    return it == j.end() ? nullptr : &*it;
  }
  void number(const std::string& key, double& out, double factor = 1.0) {
    if (const json* v = find(key)) {
      if (!v->is_number()) refuse(key, "must be a number");
      out = v->get<double>() * factor;
    }
  }
  void integer(const std::string& key, int& out) {
    if (const json* v = find(key)) {
      if (!v->is_number_integer()) refuse(key, "must be an integer");
      out = v->get<int>();
    }
  }
  void boolean(const std::string& key, bool& out) {
    if (const json* v = find(key)) {
      if (!v->is_boolean()) refuse(key, "must be true or false");
      out = v->get<bool>();
    }
  }
  template <typename E>
  void choice(const std::string& key, E& out, std::initializer_list<std::pair<const char*, E>> names) {
    const json* v = find(key);
    if (!v) return;
    std::string list;
    for (const auto& [n, e] : names) {
      if (v->is_string() && v->get<std::string>() == n) {
        out = e;
        return;
      }
      list += list.empty() ? n : std::string(", ") + n;
    }
    refuse(key, "must be one of: " + list);
  }
};

double deg(double rad) { return ga::rad_to_deg(rad); }
constexpr double kRad = ga::kPi / 180.0;

json aperture_json(const ga::ApertureOptions& a) {
  return json{{"detector_half_angle", deg(a.detector_half_angle)},
              {"source_half_angle", deg(a.source_half_angle)},
              {"tolerance", a.tolerance},
              {"max_evaluations", a.max_evaluations}};
}

ga::ApertureOptions aperture_from(const json& j) {
  ga::ApertureOptions a;
  a.detector_half_angle = j.at("detector_half_angle").get<double>() * kRad;
  a.source_half_angle = j.at("source_half_angle").get<double>() * kRad;
  a.tolerance = j.at("tolerance").get<double>();
  a.max_evaluations = j.at("max_evaluations").get<int>();
  return a;
}

}  // namespace

ga::ApertureOptions aperture_of(const gp::Rig& rig) {
  ga::ApertureOptions a;
  a.detector_half_angle = rig.aperture.half_angle();
  a.source_half_angle = rig.aperture.source_divergence;
  return a;
}

FitSettings paper_fit_settings(const gp::Rig& rig) {
  FitSettings s;
  s.options.selection = ga::FitOptions::Selection::incidence;
  s.options.incidence = 0.0;
  s.options.aperture = ga::ApertureModel::averaged;
  s.options.aperture_options = aperture_of(rig);
  return s;
}

FitInput fit_input(const std::vector<SampleRecord>& samples, const std::vector<PlannedPoint>& points,
                   const gp::Rig& rig, const FitInputOptions& options,
                   const std::vector<ReferenceRecord>& references) {
  if (!(options.relative_sigma_floor >= 0.0) || !std::isfinite(options.relative_sigma_floor))
    throw std::invalid_argument("relative_sigma_floor must be finite and >= 0 (e.g. 0.003)");
  const ga::RigOptics optics = rig_optics(rig);
  // eta from the rig: the ambient (air, 1.0 as the reduction assumes) and the sample's index.
  const double n_air = optics.ambient_index, n_glass = rig.sample.index;
  std::map<std::int64_t, double> reference_sigma;  // reading id -> relative uncertainty
  for (const ReferenceRecord& ref : references)
    if (ref.kind == "reference" && ref.relative_sigma > 0) reference_sigma[ref.id] = ref.relative_sigma;
  FitInput out;
  out.samples.reserve(samples.size());
  for (const SampleRecord& r : samples) {
    if (r.point_index < 0 || static_cast<std::size_t>(r.point_index) >= points.size())
      throw std::invalid_argument("sample of point " + std::to_string(r.point_index) + " has no planned point (" +
                                  std::to_string(points.size()) + " planned): the store is damaged");
    const PlannedPoint& p = points[static_cast<std::size_t>(r.point_index)];
    const auto medium = ga::parse_medium(p.lit_from);
    const auto lobe = ga::parse_lobe(p.side);
    const std::string where = "planned point " + std::to_string(p.index);
    if (!medium) throw std::invalid_argument(where + ": lit_from '" + p.lit_from + "' is not air or glass");
    if (!lobe) throw std::invalid_argument(where + ": side '" + p.side + "' is not reflection or transmission");
    const ga::MeasurementPoint mp{ga::deg_to_rad(p.theta_i), *medium, ga::deg_to_rad(p.theta_o), *lobe,
                                  ga::deg_to_rad(p.phi_o), 0.0};
    if (auto why = ga::validate(mp)) throw std::invalid_argument(where + ": " + *why);
    const ga::Directions d = ga::directions_from_point(mp);

    ga::MeasuredSample m;
    m.wi = d.wi;
    m.wo = d.wo;
    m.eta_i = *medium == ga::Medium::air ? n_air : n_glass;
    m.eta_t = *medium == ga::Medium::air ? n_glass : n_air;
    m.incidence = mp.theta_i;
    m.side = *lobe == ga::Lobe::reflection ? ga::Side::reflection : ga::Side::transmission;
    // The model is bsdf(wi, wo) of wi's side: undo the stored convention's factor C (reduction.hpp).
    m.value = ga::from_stored_convention(r.bsdf, optics, *medium, *lobe);
    double sigma = ga::from_stored_convention(r.bsdf_sigma, optics, *medium, *lobe);
    if (const auto ref = reference_sigma.find(r.reference_id); ref != reference_sigma.end()) {
      // (R3) without the reference's term, which every sample of this reference shares.
      m.reference = r.reference_id;
      m.reference_sigma = ref->second;
      sigma = std::sqrt(std::max(0.0, sigma * sigma - std::pow(m.value * ref->second, 2)));
    }
    const double floor = options.relative_sigma_floor * std::abs(m.value);
    m.sigma = std::max(sigma, floor);
    if (floor > sigma) ++out.sigma_floored;
    m.overload = (r.flags & kFlagOverload) != 0;
    m.masked = p.masked || (r.flags & kFlagMasked) != 0;
    m.below_floor = (r.flags & kFlagBelowFloor) != 0;
    // No positive uncertainty (nothing measured, or a zero reading with a zero spread): the
    // sample carries no usable information and a log residual would divide by zero.
    if (!m.masked && !(m.sigma > 0.0 && std::isfinite(m.sigma))) {
      m.below_floor = true;
      m.sigma = std::max(std::abs(m.value), 1e-300);
    }
    out.masked += m.masked;
    out.overload += m.overload;
    out.below_floor += m.below_floor;
    out.samples.push_back(m);
  }
  return out;
}

json to_json(const FitSettings& s) {
  const ga::FitOptions& o = s.options;
  json models = json::array();
  for (auto d : o.models) models.push_back(ga::to_string(d));
  return json{
      {"models", models},
      {"selection", name_of(o.selection)},
      {"incidence", deg(o.incidence)},
      {"incidence_tolerance", deg(o.incidence_tolerance)},
      {"side", o.side ? json(name_of(*o.side)) : json(nullptr)},
      {"alpha_min", o.alpha_min},
      {"alpha_max", o.alpha_max},
      {"phong_min_exponent", o.phong_min_exponent},
      {"fit_eta", o.fit_eta},
      {"eta_min", o.eta_min},
      {"eta_max", o.eta_max},
      {"fit_scale", o.fit_scale},
      {"scale_min", o.scale_min},
      {"scale_max", o.scale_max},
      {"loss", name_of(o.loss)},
      {"loss_scale", o.loss_scale},
      {"starts", o.starts},
      {"start_alpha_min", o.start_alpha_min},
      {"start_alpha_max", o.start_alpha_max},
      {"non_positive", name_of(o.non_positive)},
      {"aperture", name_of(o.aperture)},
      {"detector_half_angle", deg(o.aperture_options.detector_half_angle)},
      {"source_half_angle", deg(o.aperture_options.source_half_angle)},
      {"aperture_tolerance", o.aperture_options.tolerance},
      {"aperture_max_evaluations", o.aperture_options.max_evaluations},
      {"aperture_rebuild_tolerance", o.aperture_rebuild_tolerance},
      {"aperture_max_rebuilds", o.aperture_max_rebuilds},
      {"trust_region", name_of(o.trust_region)},
      {"max_iterations", o.max_iterations},
      {"function_tolerance", o.function_tolerance},
      {"parameter_tolerance", o.parameter_tolerance},
      {"nonmonotonic_steps", o.nonmonotonic_steps},
      {"inflate_sigma_by_chi2", o.inflate_sigma_by_chi2},
      {"relative_sigma_floor", s.input.relative_sigma_floor},
  };
}

FitSettings fit_settings_from_json(const json& j, const FitSettings& defaults) {
  if (!j.is_object()) throw std::invalid_argument("fit settings must be a JSON object (e.g. {\"models\":[\"ggx\"]})");
  FitSettings s = defaults;
  ga::FitOptions& o = s.options;
  Reader r{j, {}};
  if (const json* v = r.find("models")) {
    if (!v->is_array() || v->empty()) refuse("models", "must be a non-empty list, e.g. [\"ggx\",\"beckmann\"]");
    o.models.clear();
    for (const auto& m : *v) {
      const ga::Distribution d = distribution_from(m, "models");
      for (auto seen : o.models)
        if (seen == d) refuse("models", "names " + ga::to_string(d) + " twice");
      o.models.push_back(d);
    }
  }
  r.choice("selection", o.selection,
           {{"incidence", ga::FitOptions::Selection::incidence}, {"all", ga::FitOptions::Selection::all}});
  r.number("incidence", o.incidence, kRad);
  r.number("incidence_tolerance", o.incidence_tolerance, kRad);
  if (const json* v = r.find("side")) {
    if (v->is_null()) {
      o.side.reset();
    } else {
      ga::Side side{};
      r.choice("side", side, {{"reflection", ga::Side::reflection}, {"transmission", ga::Side::transmission}});
      o.side = side;
    }
  }
  r.number("alpha_min", o.alpha_min);
  r.number("alpha_max", o.alpha_max);
  r.number("phong_min_exponent", o.phong_min_exponent);
  r.boolean("fit_eta", o.fit_eta);
  r.number("eta_min", o.eta_min);
  r.number("eta_max", o.eta_max);
  r.boolean("fit_scale", o.fit_scale);
  r.number("scale_min", o.scale_min);
  r.number("scale_max", o.scale_max);
  r.choice("loss", o.loss, {{"none", ga::LossKind::none}, {"huber", ga::LossKind::huber}, {"cauchy", ga::LossKind::cauchy}});
  r.number("loss_scale", o.loss_scale);
  r.integer("starts", o.starts);
  r.number("start_alpha_min", o.start_alpha_min);
  r.number("start_alpha_max", o.start_alpha_max);
  r.choice("non_positive", o.non_positive, {{"drop", ga::NonPositivePolicy::drop}, {"floor", ga::NonPositivePolicy::floor}});
  r.choice("aperture", o.aperture, {{"point", ga::ApertureModel::point}, {"averaged", ga::ApertureModel::averaged}});
  r.number("detector_half_angle", o.aperture_options.detector_half_angle, kRad);
  r.number("source_half_angle", o.aperture_options.source_half_angle, kRad);
  r.number("aperture_tolerance", o.aperture_options.tolerance);
  r.integer("aperture_max_evaluations", o.aperture_options.max_evaluations);
  r.number("aperture_rebuild_tolerance", o.aperture_rebuild_tolerance);
  r.integer("aperture_max_rebuilds", o.aperture_max_rebuilds);
  r.choice("trust_region", o.trust_region,
           {{"levenberg_marquardt", ga::FitOptions::TrustRegion::levenberg_marquardt},
            {"dogleg", ga::FitOptions::TrustRegion::dogleg}});
  r.integer("max_iterations", o.max_iterations);
  r.number("function_tolerance", o.function_tolerance);
  r.number("parameter_tolerance", o.parameter_tolerance);
  r.boolean("nonmonotonic_steps", o.nonmonotonic_steps);
  r.boolean("inflate_sigma_by_chi2", o.inflate_sigma_by_chi2);
  r.number("relative_sigma_floor", s.input.relative_sigma_floor);
  for (const auto& [key, value] : j.items())
    if (!r.seen.count(key)) refuse(key, "is not a fit setting (see docs/api.md, POST /v1/runs/{id}/fits)");
  if (auto why = o.validate()) throw std::invalid_argument("fit settings: " + *why);
  if (o.aperture == ga::ApertureModel::averaged)
    if (auto why = ga::validate(o.aperture_options)) throw std::invalid_argument("fit settings: " + *why);
  if (!(s.input.relative_sigma_floor >= 0.0 && s.input.relative_sigma_floor < 1.0))
    refuse("relative_sigma_floor", "must be in [0, 1), e.g. 0.003");
  return s;
}

json to_json(const ga::FitReport& report) {
  json fits = json::array();
  for (std::size_t k = 0; k < report.fits.size(); ++k) {
    const ga::ModelFit& f = report.fits[k];
    json rows = json::array();
    if (k < report.validation.size())
      for (const auto& v : report.validation[k])
        rows.push_back(json{{"incidence", deg(v.incidence)},
                            {"side", name_of(v.side)},
                            {"in_fit", v.in_fit},
                            {"samples", v.samples},
                            {"log_rms", v.log_rms},
                            {"median_relative_error", v.median_relative_error}});
    fits.push_back(json{{"model", ga::to_string(f.distribution)},
                        {"ok", f.ok},
                        {"refusal", f.refusal},
                        {"alpha", f.alpha},
                        {"alpha_sigma", f.alpha_sigma},
                        {"alpha_sigma_covariance", f.alpha_sigma_covariance},
                        {"sigma_method", f.sigma_method},
                        {"eta", f.eta},
                        {"eta_sigma", f.eta_sigma},
                        {"scale", f.scale},
                        {"scale_sigma", f.scale_sigma},
                        {"scale_sigma_reference", f.scale_sigma_reference},
                        {"free_parameters", f.free_parameters},
                        {"aperture", f.aperture ? aperture_json(*f.aperture) : json(nullptr)},
                        {"aperture_rebuilds", f.aperture_rebuilds},
                        {"cost", f.cost},
                        {"chi2", f.chi2},
                        {"reduced_chi2", f.reduced_chi2},
                        {"residual_rms", f.residual_rms},
                        {"residual_scale", f.residual_scale},
                        {"log_rms", f.log_rms},
                        {"aic", f.aic},
                        {"bic", f.bic},
                        {"robust_reduced_chi2", f.robust_reduced_chi2},
                        {"reduced_chi2_bound", f.reduced_chi2_bound},
                        {"p_value", f.p_value},
                        {"describes_data", f.describes_data},
                        {"goodness", f.goodness},
                        {"iterations", f.iterations},
                        {"iterations_total", f.iterations_total},
                        {"starts_run", f.starts_run},
                        {"starts_joined", f.starts_joined},
                        {"polish_evaluations", f.polish_evaluations},
                        {"start_alpha", f.start_alpha},
                        {"time_seconds", f.time_seconds},
                        {"termination", f.termination},
                        {"samples_used", f.samples_used},
                        {"validation", rows}});
  }
  return json{{"fits", fits},
              {"best", report.best ? json(ga::to_string(*report.best)) : json(nullptr)},
              {"best_margin", report.best_margin},
              {"comparison", report.comparison},
              {"any_describes_data", report.any_describes_data},
              {"goodness", report.goodness},
              {"refusal", report.refusal ? json(*report.refusal) : json(nullptr)},
              {"samples_total", report.samples_total},
              {"samples_selected", report.samples_selected},
              {"samples_left_out", report.samples_left_out}};
}

ga::FitReport fit_report_from_json(const json& j) {
  try {
    ga::FitReport r;
    for (const auto& f : j.at("fits")) {
      ga::ModelFit m;
      m.distribution = distribution_from(f.at("model"), "fits[].model");
      m.ok = f.at("ok").get<bool>();
      m.refusal = f.at("refusal").get<std::string>();
      m.alpha = f.at("alpha").get<double>();
      m.alpha_sigma = f.at("alpha_sigma").get<double>();
      // Fits stored before issue 17 have no goodness fields: their sigma was the covariance's,
      // possibly scaled by sqrt(chi2/dof).
      m.alpha_sigma_covariance = f.value("alpha_sigma_covariance", 0.0);
      m.sigma_method = f.value("sigma_method", std::string());
      m.eta = f.at("eta").get<double>();
      m.eta_sigma = f.at("eta_sigma").get<double>();
      m.scale = f.at("scale").get<double>();
      m.scale_sigma = f.at("scale_sigma").get<double>();
      m.scale_sigma_reference = f.value("scale_sigma_reference", 0.0);  // not in fits stored before it
      m.free_parameters = f.at("free_parameters").get<int>();
      if (!f.at("aperture").is_null()) m.aperture = aperture_from(f.at("aperture"));
      m.aperture_rebuilds = f.at("aperture_rebuilds").get<int>();
      m.cost = f.at("cost").get<double>();
      m.chi2 = f.at("chi2").get<double>();
      m.reduced_chi2 = f.at("reduced_chi2").get<double>();
      m.residual_rms = f.at("residual_rms").get<double>();
      m.residual_scale = f.value("residual_scale", 0.0);
      m.log_rms = f.at("log_rms").get<double>();
      m.aic = f.at("aic").get<double>();
      m.bic = f.at("bic").get<double>();
      m.robust_reduced_chi2 = f.value("robust_reduced_chi2", 0.0);
      m.reduced_chi2_bound = f.value("reduced_chi2_bound", 0.0);
      m.p_value = f.value("p_value", 0.0);
      m.describes_data = f.value("describes_data", false);
      m.goodness = f.value("goodness", std::string());
      m.iterations = f.at("iterations").get<int>();
      m.iterations_total = f.at("iterations_total").get<int>();
      m.starts_run = f.at("starts_run").get<int>();
      m.starts_joined = f.at("starts_joined").get<int>();
      m.polish_evaluations = f.at("polish_evaluations").get<int>();
      m.start_alpha = f.at("start_alpha").get<double>();
      m.time_seconds = f.at("time_seconds").get<double>();
      m.termination = f.at("termination").get<std::string>();
      m.samples_used = f.at("samples_used").get<std::size_t>();
      std::vector<ga::ValidationRow> rows;
      for (const auto& v : f.at("validation")) {
        ga::ValidationRow row;
        row.incidence = v.at("incidence").get<double>() * kRad;
        row.side = v.at("side").get<std::string>() == "reflection" ? ga::Side::reflection : ga::Side::transmission;
        row.in_fit = v.at("in_fit").get<bool>();
        row.samples = v.at("samples").get<std::size_t>();
        row.log_rms = v.at("log_rms").get<double>();
        row.median_relative_error = v.at("median_relative_error").get<double>();
        rows.push_back(row);
      }
      r.fits.push_back(m);
      r.validation.push_back(std::move(rows));
    }
    if (!j.at("best").is_null()) r.best = distribution_from(j.at("best"), "best");
    r.best_margin = j.at("best_margin").get<double>();
    r.comparison = j.at("comparison").get<std::string>();
    r.any_describes_data = j.value("any_describes_data", false);
    r.goodness = j.value("goodness", std::string());
    if (!j.at("refusal").is_null()) r.refusal = j.at("refusal").get<std::string>();
    r.samples_total = j.at("samples_total").get<std::size_t>();
    r.samples_selected = j.at("samples_selected").get<std::size_t>();
    r.samples_left_out = j.at("samples_left_out").get<std::size_t>();
    return r;
  } catch (const json::exception& e) {
    throw std::invalid_argument(std::string("fit report: ") + e.what());
  }
}

StoredFit fit_stored_run(Store& store, std::int64_t run_id, const json& request,
                         const std::string& software_version) {
  const auto run = store.run(run_id);
  if (!run) throw std::out_of_range("no run " + std::to_string(run_id) + " (gonioctl runs lists them)");
  gp::Rig rig;
  try {
    rig = gp::parse_rig(run->rig_toml, "run " + std::to_string(run_id) + " rig snapshot");
  } catch (const gp::RigError& e) {
    throw std::invalid_argument(std::string("the run's rig snapshot does not parse: ") + e.what());
  }
  StoredFit out;
  out.settings = fit_settings_from_json(request, paper_fit_settings(rig));
  const FitInput input = fit_input(store.samples(run_id), store.planned_points(run_id), rig, out.settings.input,
                                   store.references(run_id));
  if (input.samples.empty())
    throw std::invalid_argument("run " + std::to_string(run_id) + " has no stored samples yet: fit it once points are measured");
  out.report = ga::fit(input.samples, out.settings.options);
  out.record.run_id = run_id;
  out.record.settings_json = to_json(out.settings).dump();
  out.record.result_json = json{{"report", to_json(out.report)},
                                {"input",
                                 {{"samples", input.samples.size()},
                                  {"masked", input.masked},
                                  {"overload", input.overload},
                                  {"below_floor", input.below_floor},
                                  {"sigma_floored", input.sigma_floored}}},
                                {"software_version", software_version}}
                               .dump();
  out.record.id = store.add_fit(out.record);
  for (const auto& f : store.fits(run_id))
    if (f.id == out.record.id) out.record.created_at = f.created_at;
  return out;
}

}  // namespace gonio::daemon
