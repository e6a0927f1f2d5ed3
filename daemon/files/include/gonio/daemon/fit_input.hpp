// From a stored run to the fitting stage (analysis/fit.hpp): the run's samples, its planned points
// and its rig snapshot become analysis::MeasuredSample (wi, wo from geometry.hpp's
// directions_from_point, eta from the rig, the value brought back to the radiometric incident-side
// convention that microfacet.hpp's bsdf() returns, sigma with a relative floor, flags mapped); and
// the fit's settings and report to and from JSON, so a stored fit names everything needed to run
// it again (degrees in the JSON, radians inside, design.md "Units").
#pragma once

#include <cstddef>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/analysis/fit.hpp"
#include "gonio/daemon/store.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::daemon {

// How stored samples become fit input.
struct FitInputOptions {
  // sigma = max(bsdf_sigma, relative_sigma_floor * |bsdf|). The stored uncertainty is the larger
  // of goniod's read + shot noise model and the spread of the point's few readings; the source's
  // flicker (0.1-0.3 % per reading for a stabilised laser; gonio-sim's example rig 0.2 %) is in
  // the spread only, and the spread of 2 readings is under a third of the true sigma a quarter
  // of the time. 0.3 % is that flicker plus the pointing error (encoder, following) on a steep
  // lobe. It must not exceed the noise: the earlier 1 % made the reduced chi2 of a correct model
  // ~0.07 on gonio-sim data (meaningless) and sigma(alpha) several times too large; with 0.3 %
  // the correct model's reduced chi2 is near 1 (tests/fitting) and a wrong one's far above.
  double relative_sigma_floor = 0.003;
};

// Everything a fit is run with; stored as the fit's settings_json.
struct FitSettings {
  analysis::FitOptions options;
  FitInputOptions input;
};

// The paper's protocol on this rig: every model, normal incidence only, aperture-averaged with
// the rig's detector half-angle and source divergence (the defaults of a fit request).
FitSettings paper_fit_settings(const protocol::Rig& rig);

// The rig's cone half-angles (radians), for the aperture-averaged model.
analysis::ApertureOptions aperture_of(const protocol::Rig& rig);

struct FitInput {
  std::vector<analysis::MeasuredSample> samples;  // one per stored sample, in point order
  std::size_t masked = 0, overload = 0, below_floor = 0;  // flag counts (a sample may have several)
  std::size_t sigma_floored = 0;  // samples whose sigma the relative floor raised
};

// Converts a run's stored samples. A sample whose point index is not among `points` or whose
// planned point is malformed throws std::invalid_argument naming the point (a damaged store).
// Masked points (planned or flagged) keep their geometry and are flagged masked, so the fit
// leaves them out; a sample with no positive sigma or value after the floor is flagged below_floor.
// With the run's readings (Store::references), each sample names its incident reference and that
// reference's relative uncertainty, and its sigma keeps only its own part (before the floor): the
// shared part goes to the fit's scale_sigma (analysis/fit.hpp), not into every weight.
FitInput fit_input(const std::vector<SampleRecord>& samples, const std::vector<PlannedPoint>& points,
                   const protocol::Rig& rig, const FitInputOptions& options = {},
                   const std::vector<ReferenceRecord>& references = {});

// JSON (degrees for angles). to_json writes every field; from_json starts from `defaults` and
// overrides the fields present, refusing unknown fields, wrong types and invalid options with
// std::invalid_argument naming the field and what to write instead.
nlohmann::json to_json(const FitSettings& settings);
FitSettings fit_settings_from_json(const nlohmann::json& j, const FitSettings& defaults);

nlohmann::json to_json(const analysis::FitReport& report);
analysis::FitReport fit_report_from_json(const nlohmann::json& j);

// A fit of a stored run (POST /v1/runs/{id}/fits): `request` holds the settings to change from
// paper_fit_settings of the run's rig snapshot. The fit runs on the run's stored samples and is
// stored with settings_json = to_json(settings) (POST it back to reproduce the fit) and
// result_json = {"report": to_json(report), "input": the conversion counts, "software_version"}.
// Throws std::invalid_argument for bad settings or a run with nothing stored, naming the cause;
// std::out_of_range when there is no such run.
struct StoredFit {
  FitRecord record;
  FitSettings settings;
  analysis::FitReport report;
};
StoredFit fit_stored_run(Store& store, std::int64_t run_id, const nlohmann::json& request,
                         const std::string& software_version);

}  // namespace gonio::daemon
