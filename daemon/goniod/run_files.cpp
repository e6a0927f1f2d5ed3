#include "run_files.hpp"

#include <algorithm>
#include <cmath>
#include <map>
#include <numbers>
#include <set>
#include <tuple>

#include "gonio/analysis/fit.hpp"
#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/reduction.hpp"
#include "gonio/daemon/export.hpp"
#include "gonio/daemon/fit_input.hpp"
#include "gonio/daemon/plot.hpp"
#include "gonio/daemon/rig_model.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::goniod {
namespace {

namespace gd = gonio::daemon;
namespace ga = gonio::analysis;
namespace gp = gonio::protocol;
using nlohmann::json;
using Kind = RunFileRefusal::Kind;

struct StoredRun {
  gd::RunRecord run;
  gp::Rig rig;  // the run's snapshot
  std::vector<gd::SampleRecord> samples;
  std::vector<gd::PlannedPoint> points;
};

StoredRun load(const gd::Store& store, std::int64_t run_id) {
  auto run = store.run(run_id);
  if (!run) throw RunFileRefusal(Kind::not_found, "no run " + std::to_string(run_id) + " (gonioctl runs lists them)");
  StoredRun out{*run, gp::parse_rig(run->rig_toml, "run " + std::to_string(run_id) + " rig snapshot"),
                store.samples(run_id), store.planned_points(run_id)};
  if (out.samples.empty())
    throw RunFileRefusal(Kind::conflict, "run " + std::to_string(run_id) +
                                             " has no samples yet: wait for its first point, then ask again");
  return out;
}

double number_or(const json& j, const char* key, double fallback) {
  return j.contains(key) && j[key].is_number() ? j[key].get<double>() : fallback;
}
std::string text_or(const json& j, const char* key, const std::string& fallback) {
  return j.contains(key) && j[key].is_string() ? j[key].get<std::string>() : fallback;
}

// The metadata as gonioctl export builds it from GET /v1/rig (files_commands.cpp), here from the
// run's rig snapshot in the same JSON form, so both write the same file for the same rig.
gd::ExportMetadata metadata_of(const StoredRun& r) {
  const json rig = gp::to_json(r.rig);
  gd::ExportMetadata m;
  m.run_id = std::to_string(r.run.id);
  m.software_version = r.run.software_version;
  const json sample = rig.value("sample", json::object());
  m.sample_name = text_or(sample, "name", "");
  m.lit_from = text_or(sample, "lit_from", "air");
  m.btdf_convention = text_or(sample, "btdf_convention", "incident");
  m.wavelength_nm = number_or(sample, "wavelength", 0.0);
  m.sample_index = number_or(sample, "index", 0.0);
  m.isotropic = sample.value("isotropic", true);
  const json aperture = rig.value("aperture", json::object());
  const double radius = number_or(aperture, "detector_radius", 0.0);
  const double distance = number_or(aperture, "detector_distance", 0.0);
  if (radius > 0 && distance > 0)  // a circular aperture: 2 pi (1 - cos(atan(r / d)))
    m.detector_solid_angle_sr = 2.0 * std::numbers::pi * (1.0 - std::cos(std::atan2(radius, distance)));
  return m;
}

// Stored samples with their planned geometry (the fields GET /v1/runs/{id}/samples gives).
std::vector<gd::ExportSample> export_samples(const StoredRun& r) {
  std::map<std::int64_t, const gd::PlannedPoint*> by_index;
  for (const auto& p : r.points) by_index[p.index] = &p;
  std::vector<gd::ExportSample> out;
  out.reserve(r.samples.size());
  for (const auto& s : r.samples) {
    gd::ExportSample x;
    if (const auto it = by_index.find(s.point_index); it != by_index.end()) {
      x.theta_i = it->second->theta_i;
      x.theta_o = it->second->theta_o;
      x.phi_o = it->second->phi_o;
      x.side = it->second->side;
      x.masked = it->second->masked;
    }
    x.bsdf = s.bsdf;
    x.sigma = s.bsdf_sigma;
    x.cos_corrected = s.cos_corrected;
    x.flags = s.flags;
    out.push_back(x);
  }
  return out;
}

bool same_angle(double a, double b) { return std::abs(a - b) < 1e-6; }

std::string side_word(const std::string& side) {
  if (side != "transmission" && side != "reflection")
    throw RunFileRefusal(Kind::bad_request, "'side' must be transmission or reflection, not '" + side + "'");
  return side;
}

// The run's measured lobe: transmission unless it measured reflection only (as gonioctl export).
std::string default_side(const std::vector<gd::ExportSample>& samples) {
  for (const auto& s : samples)
    if (s.side == "transmission" && !s.masked) return "transmission";
  return "reflection";
}

std::string incidences_of(const std::vector<gd::ExportSample>& samples) {
  std::set<std::pair<std::string, double>> present;
  for (const auto& s : samples)
    if (!s.masked) present.insert({s.side, std::round(s.theta_i * 1e6) / 1e6});
  std::string out;
  for (const auto& [side, theta_i] : present) {
    char text[64];
    std::snprintf(text, sizeof text, "%s%s %g", out.empty() ? "" : ", ", side.c_str(), theta_i);
    out += text;
  }
  return out;
}

const ga::ModelFit& chosen_model(const ga::FitReport& report, const std::string& model, std::int64_t fit_id) {
  std::optional<ga::Distribution> wanted = report.best;
  if (!model.empty()) {
    wanted = ga::parse_distribution(model);
    if (!wanted) throw RunFileRefusal(Kind::bad_request, "'model' must be ggx, beckmann or phong, not '" + model + "'");
  }
  if (!wanted)
    throw RunFileRefusal(Kind::conflict, "fit " + std::to_string(fit_id) +
                                             " has no accepted model (every model was refused): nothing to draw");
  for (const auto& f : report.fits)
    if (f.distribution == *wanted) {
      if (!f.ok)
        throw RunFileRefusal(Kind::conflict, "fit " + std::to_string(fit_id) + " refused " + ga::to_string(*wanted) +
                                                 ": " + f.refusal);
      return f;
    }
  throw RunFileRefusal(Kind::bad_request, "fit " + std::to_string(fit_id) + " did not fit " + model +
                                              " (GET /v1/runs/{id}/fits lists its models)");
}

ga::FitReport report_of(const gd::FitRecord& record) {
  const json result = json::parse(record.result_json, nullptr, false);
  if (result.is_discarded() || !result.contains("report"))
    throw std::runtime_error("fit " + std::to_string(record.id) + " has no readable report in the database");
  return gd::fit_report_from_json(result.at("report"));
}

const gd::FitRecord& find_fit(const std::vector<gd::FitRecord>& fits, std::int64_t fit_id, std::int64_t run_id) {
  for (const auto& f : fits)
    if (f.id == fit_id) return f;
  throw RunFileRefusal(Kind::not_found, "run " + std::to_string(run_id) + " has no fit " + std::to_string(fit_id) +
                                            " (GET /v1/runs/" + std::to_string(run_id) + "/fits lists them)");
}

}  // namespace

RunFile export_run(const gd::Store& store, std::int64_t run_id, const ExportQuery& q) {
  if (q.format != "csv" && q.format != "zemax" && q.format != "pabopto")
    throw RunFileRefusal(Kind::bad_request, "'format' must be csv, zemax or pabopto, not '" + q.format + "'");
  if (q.format == "csv" && (!q.side.empty() || q.incidence))
    throw RunFileRefusal(Kind::bad_request, "format=csv holds every side and incidence: it takes no 'side' or 'incidence'");
  if (q.format == "zemax" && q.incidence)
    throw RunFileRefusal(Kind::bad_request, "format=zemax holds every incidence of one side: it takes 'side', not 'incidence'");
  const StoredRun r = load(store, run_id);
  const gd::ExportMetadata metadata = metadata_of(r);
  const std::vector<gd::ExportSample> samples = export_samples(r);
  const std::string run = "run" + std::to_string(run_id);
  if (q.format == "csv") return {gd::write_csv(metadata, samples), "text/csv; charset=utf-8", run + ".csv"};
  if (q.format == "zemax") {
    const std::string side = q.side.empty() ? default_side(samples) : side_word(q.side);
    try {
      const gd::ZemaxTable table = gd::zemax_table(samples, side, metadata);
      return {gd::write_zemax(metadata, table), "text/plain; charset=utf-8", run + "_" + side + ".bsdf"};
    } catch (const std::invalid_argument& e) {
      throw RunFileRefusal(Kind::conflict, std::string(e.what()) + " (ask for the other side)");
    }
  }
  // pab-opto: one file per side and incidence; the query picks one (or the run has only one).
  std::vector<gd::ExportSample> picked;
  for (const auto& s : samples)
    if ((q.side.empty() || s.side == side_word(q.side)) && (!q.incidence || same_angle(s.theta_i, *q.incidence)))
      picked.push_back(s);
  const auto files = gd::write_pabopto(metadata, picked);
  if (files.empty() && q.side.empty() && !q.incidence)
    throw RunFileRefusal(Kind::conflict, "run " + std::to_string(run_id) + " has no unmasked sample to export yet");
  if (files.size() != 1)
    throw RunFileRefusal(Kind::bad_request,
                         std::string(files.empty() ? "no unmasked sample of that side and incidence"
                                                   : "pab-opto writes one file per side and incidence") +
                             ": give side= and incidence= (run " + std::to_string(run_id) + " has: " +
                             incidences_of(samples) + ")");
  return {files.begin()->second, "text/plain; charset=utf-8", run + "_" + files.begin()->first + ".txt"};
}

RunFile plot_run(const gd::Store& store, std::int64_t run_id, const PlotQuery& q) {
  if (q.format != "svg" && q.format != "png")
    throw RunFileRefusal(Kind::bad_request, "'format' must be svg or png, not '" + q.format + "'");
  const StoredRun r = load(store, run_id);
  gd::PlotOptions options;
  options.title = "run " + std::to_string(run_id) + (r.rig.sample.name.empty() ? "" : " - " + r.rig.sample.name);
  options.side = side_word(q.side);
  options.lit_from = gp::to_string(r.rig.sample.lit_from);
  options.btdf_convention = gp::to_string(r.rig.sample.btdf_convention);
  options.sample_index = r.rig.sample.index;
  if (q.fit != "none") {
    const auto fits = store.fits(run_id);
    const gd::FitRecord* record = nullptr;
    if (q.fit == "latest") {
      if (!fits.empty()) record = &fits.back();
    } else {
      const bool digits = !q.fit.empty() && q.fit.size() <= 18 && q.fit.find_first_not_of("0123456789") == std::string::npos;
      if (!digits) throw RunFileRefusal(Kind::bad_request, "'fit' must be latest, none or a fit id, not '" + q.fit + "'");
      record = &find_fit(fits, std::stoll(q.fit), run_id);
    }
    if (record) {
      const ga::FitReport report = report_of(*record);
      if (report.best) {
        const ga::ModelFit& m = chosen_model(report, "", record->id);
        options.fit = gd::FitCurve{ga::to_string(m.distribution), m.alpha, m.eta > 0 ? m.eta : r.rig.sample.index};
      }
    }
  }
  std::string svg;
  try {
    svg = gd::plot_svg(export_samples(r), options);
  } catch (const std::invalid_argument& e) {
    throw RunFileRefusal(Kind::conflict, std::string(e.what()) + " (ask for the other side, or wait for more points)");
  }
  const std::string name = "run" + std::to_string(run_id) + "_" + options.side;
  if (q.format == "svg") return {svg, "image/svg+xml", name + ".svg"};
  return {gd::svg_to_png(svg), "image/png", name + ".png"};  // throws invalid_argument without cairo
}

json fit_curve(const gd::Store& store, std::int64_t run_id, std::int64_t fit_id, const CurveQuery& q) {
  if (!(q.step >= 0.05 && q.step <= 10))
    throw RunFileRefusal(Kind::bad_request, "'step' must be from 0.05 to 10 (degrees between points)");
  const StoredRun r = load(store, run_id);
  const auto fits = store.fits(run_id);
  const gd::FitRecord& record = find_fit(fits, fit_id, run_id);
  const ga::FitReport report = report_of(record);
  const ga::ModelFit& m = chosen_model(report, q.model, fit_id);
  const ga::RigOptics optics = gd::rig_optics(r.rig);
  const double n_air = optics.ambient_index, n_glass = r.rig.sample.index;

  // The measured theta_o of every (incidence, lit side, lobe) of the run's unmasked points.
  using Group = std::tuple<double, std::string, std::string>;
  std::map<Group, std::set<double>> groups;
  std::set<std::int64_t> stored;
  for (const auto& s : r.samples) stored.insert(s.point_index);
  for (const auto& p : r.points)
    if (!p.masked && stored.count(p.index) && p.phi_o == 0.0)
      groups[{std::round(p.theta_i * 1e6) / 1e6, p.lit_from, p.side}].insert(p.theta_o);

  json curves = json::array();
  for (const auto& [group, measured] : groups) {
    const auto& [theta_i, lit_from, side] = group;
    const auto medium = ga::parse_medium(lit_from);
    const auto lobe = ga::parse_lobe(side);
    if (!medium || !lobe) continue;  // fit_input refuses such a point; nothing to draw for it
    // The measured angles exactly (the page puts the curve in the same rows as the samples) and
    // the steps between them, leaving out a step within 1e-6 deg of a measured angle.
    std::set<double> at = measured;
    const double first = *measured.begin(), last = *measured.rbegin();
    for (int k = 1; first + k * q.step < last; ++k) {
      const double t = first + k * q.step;
      const auto near = measured.lower_bound(t - 1e-6);
      if (near == measured.end() || *near > t + 1e-6) at.insert(t);
    }
    json points = json::array();
    for (const double theta_o : at) {
      const ga::MeasurementPoint mp{ga::deg_to_rad(theta_i), *medium, ga::deg_to_rad(theta_o), *lobe, 0.0, 0.0};
      if (ga::validate(mp)) continue;
      const ga::Directions d = ga::directions_from_point(mp);
      ga::MeasuredSample sample;  // the geometry fit_input gives a stored sample
      sample.wi = d.wi;
      sample.wo = d.wo;
      sample.eta_i = *medium == ga::Medium::air ? n_air : n_glass;
      sample.eta_t = *medium == ga::Medium::air ? n_glass : n_air;
      sample.incidence = mp.theta_i;
      sample.side = *lobe == ga::Lobe::reflection ? ga::Side::reflection : ga::Side::transmission;
      const double f = ga::to_stored_convention(ga::predict(m, sample), optics, *medium, *lobe);
      points.push_back(json::array({theta_o, std::isfinite(f) ? json(f) : json(nullptr)}));
    }
    curves.push_back(json{{"theta_i", theta_i}, {"lit_from", lit_from}, {"side", side}, {"points", points}});
  }
  return json{{"run_id", run_id},
              {"fit_id", fit_id},
              {"model", ga::to_string(m.distribution)},
              {"alpha", m.alpha},
              {"alpha_sigma", m.alpha_sigma},
              {"eta", m.eta > 0 ? m.eta : n_glass},
              {"scale", m.scale},
              {"aperture", m.aperture ? "averaged" : "point"},
              {"curves", curves}};
}

}  // namespace gonio::goniod
