// Signal-to-BSDF reduction (ASTM E2387 practice; physics.md "From detector signal to BSDF" and
// "The single-interface transmission rig"), its uncertainty, and its exact inverse for the simulator.
//
//   BSDF = [(S_s - D_s) / G_s] / [(S_i - D_i) / G_i] / (Omega_d cos theta_s K)            (R1)
//
// S: mean raw reading; D: dark on the same range; G: calibrated gain of the range (reading =
// G x true signal); s: the scattered light, i: the incident-beam reference (detector in the beam,
// no sample); Omega_d: detector solid angle (geometry.hpp, exact cone cap); theta_s = angle of wo
// from the normal; K = K_fresnel K_mode / C the rig corrections:
//
// K_fresnel = T^c, T = 1 - ((n_h - n_0) / (n_h + n_0))^2 (0.9587 for 1.51 in air), c = crossings of
// the hemisphere's curved face (radial, so no refraction there, only this loss):
//   lit from air,   reflection:   c = 0   (never enters the glass)
//   lit from air,   transmission: c = 1   (leaves the glass through the curved face)
//   lit from glass, transmission: c = 1   (enters through the curved face)
//   lit from glass, reflection:   c = 2   (enters, and leaves again)
// K_mode: power mode (the detector sees the whole illuminated spot) 1. Radiance mode (the detector
//   sees a field inside the spot): seen through the hemisphere (object at its centre of curvature)
//   the spot is magnified n_h / n_0 linearly, so a field collects 1 / (n_h/n_0)^2 of the light
//   leaving through the curved face; by the same optics a beam entering through it is compressed
//   onto (n_0/n_h)^2 of the area, raising the irradiance by (n_h/n_0)^2. Hence
//   air/reflection 1, air/transmission (n_0/n_h)^2, glass/transmission (n_h/n_0)^2, glass/reflection 1.
//   (Paraxial model. (R1) keeps physics.md's cos theta_s in both modes; a field-limited detector's
//   footprint factor, which would trade it for cos theta_i, is not modelled.)
// C: the stored BTDF's side convention. (R1) with C = 1 is the radiometric f(wi, wo) of wi's side
//   ("incident": what microfacet.hpp's bsdf(wi, wo) returns with eta_i of wi's medium). The
//   "transmitted" convention stores f(wo, wi) = f(wi, wo) (eta_i / eta_o)^2 (reciprocity,
//   physics.md), eta of the sample (n_s) and of the ambient (n_0): C = (n_0/n_s)^2 lit from air,
//   (n_s/n_0)^2 lit from glass, for transmission; C = 1 for reflection.
//
// Uncertainty (standard, GUM first order; readings independent):
//   u^2(S) = max(spread^2, sigma^2(S)) / N, sigma^2(S) = r^2 + G q |S| / t + (rho (S - D))^2 (R2)
//            r: read noise per reading; q |S| / (G t) the shot noise of the photocurrent S / G over
//            an integration time t, in reading units; rho: source flicker (relative, per reading);
//            the dark takes the same without the flicker term. Readings are in the instrument's
//            unit (NoiseModel::unit); the shot term is a photocurrent's and applies to amperes only
//            (a power meter's watts or a lock-in's volts: r, rho and the measured spread).
//   u^2(N) = u^2(S) + u^2(D), N = S - D
//   u^2(f) = (f / N_s)^2 u^2(N_s) + f^2 [u^2(N_i) / N_i^2 + 2 g^2]                              (R3)
//            g: relative uncertainty of each calibrated gain; (f / N_s) is written without N_s so
//            (R3) stays finite at N_s = 0.
// Cosine-corrected value (ASTM's CC-BSDF): f cos theta_s, uncertainty u(f) cos theta_s.
// Noise floor as BSDF: floor / [(S_i - D_i)/G_i Omega_d cos theta_s K] (physics.md: NEP / (P_i
// Omega_d cos theta_s)).
//
// Inverse, for the simulator:  S_s = D_s + G_s f Omega_d cos theta_s K (S_i - D_i) / G_i      (R4)
// so that reduce(expected_signal(f)) returns f to rounding (a few ulps; tests/analysis).
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <variant>

#include "gonio/analysis/geometry.hpp"

namespace gonio::analysis {

enum class DetectorMode { power, radiance };          // rig file: detector_mode
enum class SignalUnit { ampere, watt, volt };         // rig file: [detector] unit (A | W | V)
enum class BtdfConvention { incident, transmitted };  // rig file: btdf_convention

// The rig's optics, from the rig file's [sample] and [aperture] tables.
struct RigOptics {
  double sample_index = 1.51;      // n_s: the glass side of the rough face
  double hemisphere_index = 1.51;  // n_h: its curved face (index-matched to the sample)
  double ambient_index = 1.0;      // n_0: air
  DetectorMode detector_mode = DetectorMode::power;
  BtdfConvention btdf_convention = BtdfConvention::incident;
  double solid_angle = 0.0;  // Omega_d, sr: detector_solid_angle(radius, distance)
};
std::optional<std::string> validate(const RigOptics& optics);

// Which side is lit, which lobe, and cos theta_s: all the reduction needs of the geometry.
struct ScatterCase {
  Medium lit_from = Medium::air;
  Lobe lobe = Lobe::transmission;
  double cos_theta_s = 1.0;  // |wo.n|, in (0, 1]
};
ScatterCase scatter_case(const Directions& d);

// The factors of K, each kept so a stored sample can show where its K came from.
struct Corrections {
  int crossings = 0;        // of the hemisphere's curved face
  double fresnel = 1.0;     // T^crossings
  double mode = 1.0;        // K_mode
  double convention = 1.0;  // C: stored / radiometric incident-side value
  double K = 1.0;           // fresnel * mode / convention
};
Corrections corrections(const RigOptics& optics, Medium lit_from, Lobe lobe);

// One averaged reading on one range, raw: nothing here is corrected yet.
struct Reading {
  double signal = 0.0;      // S: mean of the repeats, in the instrument's unit
  double dark = 0.0;        // D: dark reading on the same range, same units
  double gain = 1.0;        // G: calibrated gain of the range
  double full_scale = 0.0;  // of the range; 0 = unknown (then only `overload` flags it)
  bool overload = false;    // the detector reported over-range
  unsigned repeats = 1;     // readings averaged into `signal`
  double spread = 0.0;      // their sample standard deviation; 0 = not measured (model only)
  unsigned dark_repeats = 1;
  double dark_spread = 0.0;
};

struct NoiseModel {
  SignalUnit unit = SignalUnit::ampere;  // of the readings; the shot term of (R2) needs amperes
  double read_noise = 0.0;        // r: rms per reading, in the readings' unit
  double integration_time = 0.0;  // t, s per reading; > 0 adds the shot noise of (R2) (amperes only)
  double relative = 0.0;          // rho: source flicker, fraction rms per reading
  double gain_relative = 0.0;     // g: relative standard uncertainty of each range gain
  double noise_floor = 0.0;       // net gain-corrected signal (S - D)/G at or below which a
                                  // reading is noise (e.g. 3 x the dark's spread); 0 flags only <= 0
};
std::optional<std::string> validate(const NoiseModel& noise);

// Standard deviation of one reading whose mean is `signal` (R2 without the 1/N): the noise the
// simulator draws and the reduction assumes when repeats give no spread.
double reading_sigma(double signal, double dark, double gain, const NoiseModel& noise, bool with_flicker = true);

struct ReductionInput {
  Reading scatter;    // S_s, D_s, G_s
  Reading reference;  // S_i, D_i, G_i
  ScatterCase geometry;
  RigOptics optics;
  NoiseModel noise;
};

// Bits of Reduced::flags (stored as an integer).
namespace reduction_flag {
inline constexpr unsigned below_noise_floor = 1u << 0;            // (S_s - D_s)/G_s <= floor
inline constexpr unsigned overload = 1u << 1;                     // scatter reading over-range
inline constexpr unsigned reference_overload = 1u << 2;           // reference reading over-range
inline constexpr unsigned reference_below_noise_floor = 1u << 3;  // reference barely above dark
}  // namespace reduction_flag
std::string describe_flags(unsigned flags);  // "below_noise_floor,overload" ("" when none)

struct Reduced {
  ReductionInput input;  // every raw input: the result is recomputable from it
  Corrections corrections;
  double ratio = 0.0;  // [(S_s - D_s)/G_s] / [(S_i - D_i)/G_i]
  double bsdf = 0.0, u_bsdf = 0.0;        // (R1), (R3); 1/sr, in optics.btdf_convention
  double cc_bsdf = 0.0, u_cc_bsdf = 0.0;  // bsdf cos theta_s
  double bsdf_floor = 0.0;                // noise_floor as a BSDF
  unsigned flags = 0;
};

// (R1)-(R3). Refused, with the reason: non-finite inputs, gain <= 0, reference not above its dark,
// cos theta_s outside (0, 1], solid angle outside (0, 2 pi], zero repeats, negative noise terms.
// A scatter signal at or below its dark is not refused: it is reduced (f <= 0) and flagged.
std::variant<Reduced, std::string> reduce(const ReductionInput& in);

// u(N_i) / N_i of an incident reference, the term of (R3) that every sample reduced with that
// reference shares: a common factor on all of them, which a fit's free scale absorbs
// (MeasuredSample::reference_sigma). Requires the reference above its dark (reduce refuses
// otherwise); 0 if it is not.
double reference_relative_sigma(const Reading& reference, const NoiseModel& noise);

// (R4): the mean scatter reading a BSDF f (in optics.btdf_convention) produces, for the range
// (gain, dark) and the incident reference of `in` (in.scatter.signal is not used).
double expected_signal(double bsdf, const ReductionInput& in);
// The same from the parts: reference_net = (S_i - D_i)/G_i.
double expected_signal(double bsdf, const ScatterCase& geometry, const RigOptics& optics,
                       double reference_net, double gain, double dark);

// Between the radiometric incident-side value f(wi, wo) (microfacet bsdf) and the stored
// convention: stored = radiometric * C (C above).
double to_stored_convention(double radiometric, const RigOptics& optics, Medium lit_from, Lobe lobe);
double from_stored_convention(double stored, const RigOptics& optics, Medium lit_from, Lobe lobe);

std::optional<DetectorMode> parse_detector_mode(std::string_view name);     // "power" | "radiance"
std::optional<BtdfConvention> parse_btdf_convention(std::string_view name);  // "incident" | "transmitted"
std::string_view to_string(DetectorMode mode);
std::string_view to_string(BtdfConvention convention);

}  // namespace gonio::analysis
