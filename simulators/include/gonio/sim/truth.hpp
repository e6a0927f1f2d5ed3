// What the simulated sample really is: the BSDF the twin's detector sees, averaged over its cone.
// By default one single-scattering model of analysis/ (what every fit can describe exactly); the
// other truths are ones no single model fits exactly, as real rough glass (issue 17):
//
//  - multiple scattering (--multiple-scattering): the Smith microsurface's random walk of Heitz
//    et al. 2016 (analysis/multiple_scattering.hpp). The value is the walk's whole BSDF: its
//    single-scattering part is analysis::bsdf_height_correlated (eqs. 20/21 with the
//    height-correlated G2, averaged with the aperture rule of the analytic model), its higher
//    orders the walk's next-event estimate in the detector cone. Computed once per pose (wi, wo,
//    cone), in batches of walks until its Monte Carlo error is a tenth of the detector's relative
//    noise (or the walk cap is reached: counted and reported), and cached: a settled pose is read
//    many times, and a pose costs milliseconds.
//  - a mixture of roughnesses (--sample-mixture W:ALPHA,W:ALPHA...): sum_k w_k <f_k>, each of the
//    sample model's distribution at alpha_k (the aperture average is linear).
//  - a table (--sample-table FILE): a measured BSDF, the project's own CSV export
//    (docs/file-formats.md), in plane: bilinear in (theta_i, theta_o) per side, mirrored through
//    the normal (theta_i, theta_o) -> (-theta_i, -theta_o) for an isotropic sample's missing half.
//    It is already what a detector measured, so it is not averaged again; its lit side and BTDF
//    convention must be the rig's. A pose outside the table reads 0 and is counted.
#pragma once

#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/geometry.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/reduction.hpp"

namespace gonio::sim {

struct MixtureComponent {
  double weight = 1.0;
  double alpha = 0.0;
  bool operator==(const MixtureComponent&) const = default;
};

struct TruthOptions {
  bool multiple_scattering = false;
  std::vector<MixtureComponent> mixture;  // empty: one roughness (the model's alpha)
  std::string table_path;                 // empty: no table
  // The random walk: walks per batch, the cap per pose, and the 1-sigma Monte Carlo error of a
  // pose's value, relative to it, at which it stops (gonio-sim: a tenth of [simulator]
  // relative_noise).
  std::int64_t batch_walks = 20000;
  std::int64_t max_walks = 400000;
  double target_relative_error = 2e-4;
  std::uint64_t seed = 1;

  std::optional<std::string> validate() const;  // nullopt when valid, else what is wrong
  const char* kind() const;  // "single" | "multiple-scattering" | "mixture" | "table"
};

// "0.7:0.2,0.3:0.8" -> {{0.7, 0.2}, {0.3, 0.8}}; throws std::invalid_argument naming the part.
std::vector<MixtureComponent> parse_mixture(const std::string& text);

// A measured in-plane BSDF read from a CSV export, in the stored convention of its file.
class BsdfTable {
 public:
  // Throws std::runtime_error naming the file, line and what is wrong.
  static BsdfTable load(const std::string& path);
  analysis::Medium lit_from() const { return lit_from_; }
  analysis::BtdfConvention btdf_convention() const { return convention_; }
  std::size_t rows() const { return rows_; }
  // The value at (theta_i, theta_o) in radians on one side, or nullopt outside the table.
  std::optional<double> lookup(analysis::Lobe side, double theta_i, double theta_o) const;

 private:
  struct Curve {
    std::vector<double> theta_o, bsdf;  // sorted by theta_o, radians
  };
  std::optional<double> along(const std::map<double, Curve>& curves, double theta_i, double theta_o) const;
  analysis::Medium lit_from_ = analysis::Medium::air;
  analysis::BtdfConvention convention_ = analysis::BtdfConvention::incident;
  std::map<double, Curve> reflection_, transmission_;  // by theta_i, radians
  std::size_t rows_ = 0;
};

class SampleTruth {
 public:
  // Throws std::invalid_argument when the options or the model are refused or the table does not
  // suit the rig (BTDF convention), std::runtime_error when the table cannot be read.
  SampleTruth(const analysis::Microfacet<double>& model, TruthOptions options, const analysis::RigOptics& rig);

  // The aperture average of the BSDF for this pair, in the rig's stored convention (what the
  // reduction returns), with the pair's lit side and lobe.
  double stored_average(const analysis::Directions& d, double eta_i, double eta_t,
                        const analysis::ApertureOptions& aperture) const;

  const TruthOptions& options() const { return options_; }
  // {"kind":..., and per kind: "poses", "walks", "max_relative_error", "poses_over_target";
  //  "components"; "rows", "outside"}
  nlohmann::json report() const;

 private:
  double radiometric_average(const analysis::Directions& d, double eta_i, double eta_t,
                             const analysis::ApertureOptions& aperture) const;
  double walk_average(const analysis::Directions& d, double eta_i, double eta_t,
                      const analysis::ApertureOptions& aperture) const;

  analysis::Microfacet<double> model_;
  TruthOptions options_;
  analysis::RigOptics rig_;
  std::optional<BsdfTable> table_;

  struct Pose {
    double value = 0, sigma = 0;
    std::int64_t walks = 0;
  };
  mutable std::mutex mutex_;
  mutable std::map<std::vector<std::int64_t>, Pose> poses_;  // the walk's values by pose
  mutable std::int64_t total_walks_ = 0, over_target_ = 0, outside_ = 0;
  mutable double max_relative_error_ = 0;
};

}  // namespace gonio::sim
