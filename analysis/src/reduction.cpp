// Signal-to-BSDF reduction; equations (R1)-(R4) in reduction.hpp.
#include "gonio/analysis/reduction.hpp"

#include <algorithm>
#include <cmath>
#include <cstdio>

namespace gonio::analysis {
namespace {

constexpr double kElementaryCharge = 1.602176634e-19;  // C (SI 2019, exact)

std::string num(double x) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.9g", x);
  return buf;
}

double sq(double x) { return x * x; }

// Omega_d cos theta_s K: one function for (R1) and (R4), so the two round the same way.
double denominator(const ScatterCase& g, const RigOptics& o, const Corrections& c) {
  return o.solid_angle * g.cos_theta_s * c.K;
}

std::optional<std::string> check_reading(const Reading& r, const char* which) {
  const std::string w = which;
  if (!std::isfinite(r.signal) || !std::isfinite(r.dark))
    return w + " signal or dark is not finite (signal " + num(r.signal) + ", dark " + num(r.dark) + ")";
  if (!(r.gain > 0) || !std::isfinite(r.gain))
    return w + " gain is " + num(r.gain) + "; the range's calibrated gain must be > 0";
  if (r.repeats == 0 || r.dark_repeats == 0) return w + " has zero repeats; at least one reading is needed";
  if (!(r.spread >= 0) || !(r.dark_spread >= 0) || !std::isfinite(r.spread) || !std::isfinite(r.dark_spread))
    return w + " spread must be a finite standard deviation >= 0";
  if (!(r.full_scale >= 0) || !std::isfinite(r.full_scale))
    return w + " full_scale must be >= 0 (0 = unknown)";
  return std::nullopt;
}

bool over_range(const Reading& r) {
  return r.overload || (r.full_scale > 0 && std::abs(r.signal) >= r.full_scale);
}

// u^2 of a mean reading (R2): the larger of the measured spread and the noise model.
double variance_of_mean(double signal, double dark, double gain, double spread, unsigned n,
                        const NoiseModel& noise, bool with_flicker) {
  const double model = sq(reading_sigma(signal, dark, gain, noise, with_flicker));
  return std::max(sq(spread), model) / static_cast<double>(n);
}

// u^2(N) for N = S - D, the dark read with the same model minus the flicker.
double variance_of_net(const Reading& r, const NoiseModel& noise) {
  return variance_of_mean(r.signal, r.dark, r.gain, r.spread, r.repeats, noise, true) +
         variance_of_mean(r.dark, r.dark, r.gain, r.dark_spread, r.dark_repeats, noise, false);
}

}  // namespace

std::optional<std::string> validate(const RigOptics& o) {
  for (const auto& [v, name] : {std::pair{o.sample_index, "sample_index"},
                                std::pair{o.hemisphere_index, "hemisphere_index"},
                                std::pair{o.ambient_index, "ambient_index"}})
    if (!(v >= 1.0) || !std::isfinite(v))
      return std::string(name) + " = " + num(v) + "; a refractive index must be finite and >= 1";
  if (!(o.solid_angle > 0) || !(o.solid_angle <= 2.0 * kPi))
    return "detector solid angle = " + num(o.solid_angle) +
           " sr; it must be in (0, 2 pi]: set the aperture radius and distance";
  return std::nullopt;
}

std::optional<std::string> validate(const NoiseModel& n) {
  for (const auto& [v, name] : {std::pair{n.read_noise, "read_noise"},
                                std::pair{n.integration_time, "integration_time"},
                                std::pair{n.relative, "relative"}, std::pair{n.gain_relative, "gain_relative"},
                                std::pair{n.noise_floor, "noise_floor"}})
    if (!(v >= 0) || !std::isfinite(v)) return std::string("noise ") + name + " = " + num(v) + "; it must be finite and >= 0";
  return std::nullopt;
}

ScatterCase scatter_case(const Directions& d) { return {lit_side(d), lobe_of(d), scatter_cos(d)}; }

Corrections corrections(const RigOptics& o, Medium lit_from, Lobe lobe) {
  Corrections c;
  const bool air = lit_from == Medium::air;
  const bool refl = lobe == Lobe::reflection;
  c.crossings = air ? (refl ? 0 : 1) : (refl ? 2 : 1);
  const double r = (o.hemisphere_index - o.ambient_index) / (o.hemisphere_index + o.ambient_index);
  const double T = 1.0 - r * r;
  c.fresnel = c.crossings == 0 ? 1.0 : (c.crossings == 1 ? T : T * T);
  if (o.detector_mode == DetectorMode::radiance && !refl) {
    const double m2 = sq(o.hemisphere_index / o.ambient_index);
    // Out through the curved face: the field sees 1/m^2 of the spot; in through it: the beam is
    // compressed m^2. Reflection either crosses not at all or both ways (1).
    c.mode = air ? 1.0 / m2 : m2;
  }
  if (o.btdf_convention == BtdfConvention::transmitted && !refl) {
    const double e2 = sq(o.sample_index / o.ambient_index);
    c.convention = air ? 1.0 / e2 : e2;  // (eta_i / eta_o)^2
  }
  c.K = c.fresnel * c.mode / c.convention;
  return c;
}

double reading_sigma(double signal, double dark, double gain, const NoiseModel& n, bool with_flicker) {
  double v = sq(n.read_noise);
  // Shot noise of the photocurrent |S|/G in a bandwidth 1/(2t), scaled back to reading units; a
  // reading in watts or volts is no photocurrent, and q would give it a meaningless term.
  if (n.integration_time > 0 && n.unit == SignalUnit::ampere)
    v += gain * kElementaryCharge * std::abs(signal) / n.integration_time;
  if (with_flicker) v += sq(n.relative * (signal - dark));
  return std::sqrt(v);
}

std::string describe_flags(unsigned flags) {
  std::string out;
  const auto add = [&](unsigned bit, const char* name) {
    if (flags & bit) out += (out.empty() ? "" : ",") + std::string(name);
  };
  add(reduction_flag::below_noise_floor, "below_noise_floor");
  add(reduction_flag::overload, "overload");
  add(reduction_flag::reference_overload, "reference_overload");
  add(reduction_flag::reference_below_noise_floor, "reference_below_noise_floor");
  return out;
}

double reference_relative_sigma(const Reading& reference, const NoiseModel& noise) {
  const double net = reference.signal - reference.dark;
  if (!(net > 0)) return 0.0;
  return std::sqrt(variance_of_net(reference, noise)) / net;
}

std::variant<Reduced, std::string> reduce(const ReductionInput& in) {
  if (auto e = check_reading(in.scatter, "scatter reading:")) return std::move(*e);
  if (auto e = check_reading(in.reference, "reference reading:")) return std::move(*e);
  if (auto e = validate(in.optics)) return std::move(*e);
  if (auto e = validate(in.noise)) return std::move(*e);
  const double cos_s = in.geometry.cos_theta_s;
  if (!(cos_s > 0) || !(cos_s <= 1))
    return "cos theta_s = " + num(cos_s) + "; it must be in (0, 1] (the detector at or past grazing)";
  const double net_i = in.reference.signal - in.reference.dark;
  if (!(net_i > 0))
    return "reference signal " + num(in.reference.signal) + " is not above its dark " +
           num(in.reference.dark) + ": re-measure the incident beam (is the source on, the range right?)";

  Reduced r;
  r.input = in;
  r.corrections = corrections(in.optics, in.geometry.lit_from, in.geometry.lobe);
  const double net_s = in.scatter.signal - in.scatter.dark;
  const double ref = net_i / in.reference.gain;  // gain-corrected incident power
  const double den = denominator(in.geometry, in.optics, r.corrections);
  r.ratio = (net_s / in.scatter.gain) / ref;
  r.bsdf = r.ratio / den;
  r.cc_bsdf = r.bsdf * cos_s;

  // (R3); c = f / N_s written out so N_s = 0 is fine.
  const double c = 1.0 / (in.scatter.gain * ref * den);
  const double rel2 = sq(reference_relative_sigma(in.reference, in.noise)) + 2.0 * sq(in.noise.gain_relative);
  r.u_bsdf = std::sqrt(sq(c) * variance_of_net(in.scatter, in.noise) + sq(r.bsdf) * rel2);
  r.u_cc_bsdf = r.u_bsdf * cos_s;
  r.bsdf_floor = in.noise.noise_floor / (ref * den);

  if (net_s / in.scatter.gain <= in.noise.noise_floor) r.flags |= reduction_flag::below_noise_floor;
  if (over_range(in.scatter)) r.flags |= reduction_flag::overload;
  if (over_range(in.reference)) r.flags |= reduction_flag::reference_overload;
  if (ref <= in.noise.noise_floor) r.flags |= reduction_flag::reference_below_noise_floor;
  return r;
}

double expected_signal(double bsdf, const ScatterCase& geometry, const RigOptics& optics,
                       double reference_net, double gain, double dark) {
  const Corrections c = corrections(optics, geometry.lit_from, geometry.lobe);
  return dark + gain * (bsdf * denominator(geometry, optics, c) * reference_net);
}

double expected_signal(double bsdf, const ReductionInput& in) {
  const double ref = (in.reference.signal - in.reference.dark) / in.reference.gain;
  return expected_signal(bsdf, in.geometry, in.optics, ref, in.scatter.gain, in.scatter.dark);
}

double to_stored_convention(double radiometric, const RigOptics& optics, Medium lit_from, Lobe lobe) {
  return radiometric * corrections(optics, lit_from, lobe).convention;
}
double from_stored_convention(double stored, const RigOptics& optics, Medium lit_from, Lobe lobe) {
  return stored / corrections(optics, lit_from, lobe).convention;
}

std::optional<DetectorMode> parse_detector_mode(std::string_view name) {
  if (name == "power") return DetectorMode::power;
  if (name == "radiance") return DetectorMode::radiance;
  return std::nullopt;
}
std::optional<BtdfConvention> parse_btdf_convention(std::string_view name) {
  if (name == "incident") return BtdfConvention::incident;
  if (name == "transmitted") return BtdfConvention::transmitted;
  return std::nullopt;
}
std::string_view to_string(DetectorMode mode) { return mode == DetectorMode::power ? "power" : "radiance"; }
std::string_view to_string(BtdfConvention c) {
  return c == BtdfConvention::incident ? "incident" : "transmitted";
}

}  // namespace gonio::analysis
