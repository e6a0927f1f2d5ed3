// The plot SVG is well-formed XML with one measured, error-bar and fit path per incidence.
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <string>
#include <vector>

#include "gonio/daemon/plot.hpp"

namespace gd = gonio::daemon;

namespace {

// A small well-formedness check: every tag closes in order, attributes are quoted.
bool well_formed(const std::string& xml, std::string& why) {
  std::vector<std::string> stack;
  std::size_t at = 0;
  while ((at = xml.find('<', at)) != std::string::npos) {
    const std::size_t end = xml.find('>', at);
    if (end == std::string::npos) return why = "unterminated tag", false;
    const std::string tag = xml.substr(at + 1, end - at - 1);
    at = end + 1;
    if (tag.starts_with('?')) continue;
    if (std::count(tag.begin(), tag.end(), '"') % 2) return why = "odd quotes in <" + tag + ">", false;
    if (tag.starts_with('/')) {
      if (stack.empty() || stack.back() != tag.substr(1)) return why = "mismatched </" + tag + ">", false;
      stack.pop_back();
    } else if (!tag.ends_with('/')) {
      stack.push_back(tag.substr(0, tag.find(' ')));
    }
  }
  if (!stack.empty()) return why = "unclosed <" + stack.back() + ">", false;
  return true;
}

std::size_t count(const std::string& text, const std::string& needle) {
  std::size_t n = 0;
  for (std::size_t at = text.find(needle); at != std::string::npos; at = text.find(needle, at + 1)) ++n;
  return n;
}

std::vector<gd::ExportSample> run_of(const gd::FitCurve& fit, const gd::PlotOptions& o) {
  std::vector<gd::ExportSample> out;
  for (const double theta_i : {0.0, 30.0, 60.0, 80.0})
    for (double theta_o = -85; theta_o <= 85; theta_o += 5) {
      const double f = gd::model_bsdf(fit, o, theta_i, theta_o);
      out.push_back({theta_i, theta_o, 0, "transmission", f * 1.02, 0.01 * f + 1e-6, 0, 0, false});
    }
  return out;
}

gd::PlotOptions with_fit() {
  gd::PlotOptions o;
  o.sample_index = 1.51;
  o.fit.emplace();
  o.fit->model = "ggx";
  o.fit->alpha = 0.394;
  o.fit->eta = 1.51;
  return o;
}

}  // namespace

TEST(Plot, OneCurvePerIncidenceWithFitAndCriticalAngle) {
  gd::PlotOptions o = with_fit();
  o.title = "run 1 <ground glass>";
  const auto samples = run_of(*o.fit, o);
  const std::string svg = gd::plot_svg(samples, o);
  std::string why;
  EXPECT_TRUE(well_formed(svg, why)) << why;
  EXPECT_EQ(count(svg, "class=\"measured\""), 4u);
  EXPECT_EQ(count(svg, "class=\"errors\""), 4u);
  EXPECT_EQ(count(svg, "class=\"fit\""), 4u);
  EXPECT_EQ(count(svg, "class=\"critical\""), 2u);
  for (const char* id : {"measured-0\"", "measured-30\"", "fit-60\"", "fit-80\""})
    EXPECT_NE(svg.find(std::string("id=\"") + id), std::string::npos) << id;
  EXPECT_NE(svg.find("&lt;ground glass&gt;"), std::string::npos);
  // Without a fit: no fit paths.
  gd::PlotOptions bare;
  bare.sample_index = 1.51;
  EXPECT_EQ(count(gd::plot_svg(samples, bare), "class=\"fit\""), 0u);
}

TEST(Plot, ResidualPlotHasOneCurvePerIncidenceAndNeedsAFit) {
  const gd::PlotOptions o = with_fit();
  const auto samples = run_of(*o.fit, o);
  const std::string svg = gd::residual_svg(samples, o);
  std::string why;
  EXPECT_TRUE(well_formed(svg, why)) << why;
  EXPECT_EQ(count(svg, "class=\"residual\""), 4u);
  gd::PlotOptions no_fit;
  EXPECT_THROW(gd::residual_svg(samples, no_fit), std::invalid_argument);
  gd::PlotOptions bad = with_fit();
  bad.fit->model = "lambert";
  EXPECT_THROW(gd::plot_svg(samples, bad), std::invalid_argument);
  EXPECT_THROW(gd::plot_svg({}, o), std::invalid_argument);
}

TEST(Plot, ModelFollowsTheBtdfConvention) {
  gd::PlotOptions o;
  const gd::FitCurve fit{"ggx", 0.3, 1.5};
  const double incident = gd::model_bsdf(fit, o, 30, 20);
  o.btdf_convention = "transmitted";
  EXPECT_NEAR(gd::model_bsdf(fit, o, 30, 20), incident / (1.5 * 1.5), 1e-12 * incident);
  EXPECT_GT(incident, 0);
}

TEST(Plot, PngHasTheSignatureAndTheSize) {
  gd::PlotOptions o = with_fit();
  o.width = 640;
  o.height = 480;
  const std::string svg = gd::plot_svg(run_of(*o.fit, o), o);
  std::string png;
  try {
    png = gd::svg_to_png(svg);
  } catch (const std::invalid_argument& e) {
    GTEST_SKIP() << e.what();
  }
  ASSERT_GT(png.size(), 33u);
  EXPECT_EQ(png.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  EXPECT_EQ(png.substr(12, 4), "IHDR");
  const auto be32 = [&](std::size_t at) {
    return (static_cast<unsigned>(static_cast<unsigned char>(png[at])) << 24) |
           (static_cast<unsigned>(static_cast<unsigned char>(png[at + 1])) << 16) |
           (static_cast<unsigned>(static_cast<unsigned char>(png[at + 2])) << 8) |
           static_cast<unsigned>(static_cast<unsigned char>(png[at + 3]));
  };
  EXPECT_EQ(be32(16), 640u);
  EXPECT_EQ(be32(20), 480u);
  // Something was drawn: a blank 640x480 PNG compresses to well under 2 kB.
  EXPECT_GT(png.size(), 4000u);
}
