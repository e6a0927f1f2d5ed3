// The operator's figure of a run: BSDF against theta_o, one curve per incidence, log scale,
// measured points with 1-sigma error bars, the fitted model as lines, the critical angle marked;
// and the residual plot (measured - model) / sigma. Pure: samples in, SVG text out. Every curve
// is a <path> with an id ("measured-30", "errors-30", "fit-30", "residual-30") so tests and
// scripts can find it.
#pragma once

#include <optional>
#include <string>
#include <vector>

#include "gonio/daemon/export.hpp"

namespace gonio::daemon {

// A fitted model as the caller has it (from GET /v1/runs/{id}/fits or by hand).
struct FitCurve {
  std::string model = "ggx";  // ggx | beckmann | phong
  double alpha = 0.5;         // alpha_g, alpha_b or the Phong exponent
  double eta = 1.5;           // the sample's index
};

struct PlotOptions {
  std::string title;
  std::string side = "transmission";          // which side's samples to draw
  std::string lit_from = "air";               // air | glass
  std::string btdf_convention = "incident";   // incident | transmitted
  double sample_index = 1.5;                  // for the critical angle
  std::optional<FitCurve> fit;
  int width = 800, height = 560;              // pixels
};

// Throws std::invalid_argument when there is nothing to draw (no positive unmasked sample of
// options.side) or the fit is unusable (unknown model, alpha refused by analysis::validate).
std::string plot_svg(const std::vector<ExportSample>& samples, const PlotOptions& options);
// Residuals need options.fit; throws std::invalid_argument without it.
std::string residual_svg(const std::vector<ExportSample>& samples, const PlotOptions& options);

// The model's f_s in 1/sr at an in-plane point (degrees, signed as in docs/geometry.md), in the
// stored BTDF convention.
// PNG bytes of an SVG written by plot_svg or residual_svg, drawn with cairo from the same
// elements (rect, path of M/L, circle, text). Throws std::invalid_argument when the build has
// no cairo (the message says what to install).
std::string svg_to_png(const std::string& svg);

double model_bsdf(const FitCurve& fit, const PlotOptions& options, double theta_i, double theta_o);

}  // namespace gonio::daemon
