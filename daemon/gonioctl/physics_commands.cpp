#include "physics_commands.hpp"

#include <cmath>
#include <cstdio>
#include <iostream>
#include <numbers>
#include <optional>
#include <random>
#include <sstream>
#include <string>
#include <vector>

#include "gonio/analysis/albedo.hpp"
#include "gonio/analysis/aperture.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/analysis/multiple_scattering.hpp"
#include "gonio/analysis/sampling.hpp"

namespace gonio::cli {
namespace {

namespace ga = gonio::analysis;
constexpr double kDeg = std::numbers::pi / 180.0;

// Exit codes a script can rely on: 0 done, 1 bad input data on stdin, 2 bad arguments.
constexpr int kBadInput = 1;
constexpr int kBadArguments = 2;

struct ModelOptions {
  std::string model = "ggx";
  double alpha = 0.5;
  double eta_i = 1.0;
  double eta_t = 1.5;
  std::string g1 = "exact";
};

void add_model_options(CLI::App* cmd, ModelOptions& o) {
  cmd->add_option("--model", o.model, "microfacet distribution")
      ->check(CLI::IsMember({"ggx", "beckmann", "phong"}))
      ->required();
  cmd->add_option("--alpha", o.alpha, "roughness alpha_g / alpha_b, or the Phong exponent alpha_p")
      ->required();
  cmd->add_option("--eta-i", o.eta_i, "refractive index of the medium the light comes from")
      ->required();
  cmd->add_option("--eta-t", o.eta_t, "refractive index across the interface")->required();
  cmd->add_option("--g1", o.g1, "Smith G1: exact, or the paper's rational fit (Beckmann, Phong)")
      ->check(CLI::IsMember({"exact", "rational"}));
}

// The model, or a message saying what is wrong with the arguments.
std::optional<ga::Microfacet<double>> make_model(const ModelOptions& o, std::string& error) {
  ga::Microfacet<double> m;
  m.distribution = ga::parse_distribution(o.model).value_or(ga::Distribution::ggx);  // CLI11 checked
  m.alpha = o.alpha;
  m.g1_form = o.g1 == "rational" ? ga::G1Form::rational : ga::G1Form::exact;
  if (auto why = ga::validate(m)) {
    error = "--alpha " + std::to_string(o.alpha) + ": " + *why;
    return std::nullopt;
  }
  if (auto why = ga::validate_indices(o.eta_i, o.eta_t)) {
    error = "--eta-i/--eta-t: " + *why;
    return std::nullopt;
  }
  return m;
}

void print_number(double x) { std::printf("%.17g", x); }

// Splits a CSV record into numbers; nullopt with a reason if a field is not a finite number.
std::optional<std::vector<double>> parse_numbers(const std::string& text, std::string& error) {
  std::vector<double> out;
  std::stringstream stream(text);
  std::string field;
  while (std::getline(stream, field, ',')) {
    const char* begin = field.c_str();
    char* end = nullptr;
    const double v = std::strtod(begin, &end);
    while (end && (*end == ' ' || *end == '\t' || *end == '\r')) ++end;
    if (end == begin || (end && *end != '\0') || !std::isfinite(v)) {
      error = "'" + field + "' is not a finite number";
      return std::nullopt;
    }
    out.push_back(v);
  }
  return out;
}

// A unit direction from "x,y,z"; non-unit vectors are refused rather than silently normalised,
// since a wrong length usually means a wrong convention upstream.
std::optional<ga::Vec3d> parse_direction(const std::vector<double>& v, size_t at, std::string& error) {
  const ga::Vec3d d{v[at], v[at + 1], v[at + 2]};
  const double len = ga::length(d);
  if (std::abs(len - 1.0) > 1e-6) {
    error = "direction (" + std::to_string(d.x) + ", " + std::to_string(d.y) + ", " +
            std::to_string(d.z) + ") is not a unit vector (length " + std::to_string(len) + ")";
    return std::nullopt;
  }
  return d / len;
}

std::optional<ga::Vec3d> direction_option(const std::string& name, const std::string& text,
                                          std::string& error) {
  auto numbers = parse_numbers(text, error);
  if (!numbers || numbers->size() != 3) {
    error = name + " " + text + ": expected x,y,z" + (numbers ? "" : " (" + error + ")");
    return std::nullopt;
  }
  auto d = parse_direction(*numbers, 0, error);
  if (!d) error = name + ": " + error;
  return d;
}

// wi must lie in the eta_i medium: the upper half-space (z > 0) or the lower one (z < 0).
bool check_wi(const ga::Vec3d& wi, std::string& error) {
  if (wi.z == 0.0) {
    error = "--wi lies in the surface plane (z = 0): no light reaches the interface";
    return false;
  }
  return true;
}

int fail(int code, const std::string& message) {
  std::cerr << "gonioctl: " << message << "\n";
  return code;
}

int run_eval(const ModelOptions& o) {
  std::string error;
  const auto model = make_model(o, error);
  if (!model) return fail(kBadArguments, error);
  std::string line;
  long number = 0;
  while (std::getline(std::cin, line)) {
    ++number;
    if (line.empty() || line[0] == '#') continue;
    auto v = parse_numbers(line, error);
    if (!v || v->size() != 6) {
      return fail(kBadInput, "stdin line " + std::to_string(number) +
                                 ": expected ix,iy,iz,ox,oy,oz" + (v ? "" : " (" + error + ")"));
    }
    auto wi = parse_direction(*v, 0, error);
    auto wo = wi ? parse_direction(*v, 3, error) : std::nullopt;
    if (!wi || !wo) return fail(kBadInput, "stdin line " + std::to_string(number) + ": " + error);
    print_number(ga::bsdf(*model, *wi, *wo, o.eta_i, o.eta_t));
    std::printf("\n");
  }
  return 0;
}

ga::SamplingMethod method_from(const std::string& name) {
  if (name == "walter") return ga::SamplingMethod::walter;
  if (name == "walter-widened") return ga::SamplingMethod::walter_widened;
  return ga::SamplingMethod::visible;
}

struct SampleOptions {
  std::string wi;
  long count = 1000;
  std::uint64_t seed = 1;
  std::string method = "walter";
};

int run_sample(const ModelOptions& o, const SampleOptions& s) {
  std::string error;
  const auto model = make_model(o, error);
  if (!model) return fail(kBadArguments, error);
  const auto wi = direction_option("--wi", s.wi, error);
  if (!wi || !check_wi(*wi, error)) return fail(kBadArguments, error);
  const auto method = method_from(s.method);
  if (auto why = ga::sampling_supported(model->distribution, method))
    return fail(kBadArguments, "--method " + s.method + ": " + *why);
  std::mt19937_64 rng(s.seed);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  // A draw that yields no direction (a backfacing microfacet, or refraction to the wrong side)
  // prints no line: it counts as weight 0, so sum(weight) / count still estimates the albedo.
  for (long k = 0; k < s.count; ++k) {
    const double u_select = u(rng), u1 = u(rng), u2 = u(rng);
    const auto sample = ga::sample_bsdf(*model, *wi, o.eta_i, o.eta_t, u_select, u1, u2, method);
    if (!sample) continue;
    print_number(sample->wo.x);
    std::printf(",");
    print_number(sample->wo.y);
    std::printf(",");
    print_number(sample->wo.z);
    std::printf(",");
    print_number(sample->weight);
    std::printf(",");
    print_number(sample->pdf);
    std::printf("\n");
  }
  return 0;
}

struct AlbedoCli {
  double theta_i = 0.0;
  bool multiple_scattering = false;
  long samples = 100000;
  std::uint64_t seed = 1;
  bool verbose = false;
};

// R,T of the random walk (multiple_scattering.hpp); with --verbose also their standard errors,
// the single-scattering part and the mean bounce count.
int run_albedo_walk(const ga::Microfacet<double>& model, const ModelOptions& o, const AlbedoCli& a,
                    const ga::Vec3d& wi) {
  if (model.g1_form != ga::G1Form::exact)
    return fail(kBadArguments, "--multiple-scattering walks the exact Smith Lambda: drop --g1 rational");
  ga::WalkOptions options;
  options.walks = a.samples;
  std::mt19937_64 rng(a.seed);
  const ga::WalkResult r = ga::random_walk(model, wi, o.eta_i, o.eta_t, {}, options, rng);
  if (r.walked != model.distribution)
    std::cerr << "gonioctl: note: " << o.model << " has no visible-normal sampler; it walks as "
              << ga::to_string(r.walked) << " alpha " << r.alpha_walked << "\n";
  if (r.lost > 0)
    std::cerr << "gonioctl: warning: " << r.lost << " of " << r.walks
              << " walks were still on the surface after " << options.max_bounces
              << " bounces; they count in neither R nor T\n";
  print_number(r.R.value);
  std::printf(",");
  print_number(r.T.value);
  if (a.verbose) {
    for (double x : {r.R.sigma, r.T.sigma, r.R_single.value, r.T_single.value, r.mean_bounces}) {
      std::printf(",");
      print_number(x);
    }
  }
  std::printf("\n");
  return 0;
}

int run_albedo(const ModelOptions& o, const AlbedoCli& cli) {
  std::string error;
  const auto model = make_model(o, error);
  if (!model) return fail(kBadArguments, error);
  const double theta_i_deg = cli.theta_i;
  if (!(theta_i_deg >= 0.0 && theta_i_deg < 90.0))
    return fail(kBadArguments, "--theta-i must be in [0, 90) degrees");
  const ga::Vec3d wi{std::sin(theta_i_deg * kDeg), 0.0, std::cos(theta_i_deg * kDeg)};
  if (cli.multiple_scattering) return run_albedo_walk(*model, o, cli, wi);
  if (cli.verbose) return fail(kBadArguments, "--verbose goes with --multiple-scattering");
  const ga::Albedo a = ga::albedo(*model, wi, o.eta_i, o.eta_t);
  print_number(a.R);
  std::printf(",");
  print_number(a.T);
  std::printf("\n");
  return 0;
}

struct ApertureCli {
  std::string wi, wo;
  double half_angle = 0.5;
  double source_half_angle = 0.0;
  double tolerance = 1e-4;
};

int run_aperture(const ModelOptions& o, const ApertureCli& a) {
  std::string error;
  const auto model = make_model(o, error);
  if (!model) return fail(kBadArguments, error);
  const auto wi = direction_option("--wi", a.wi, error);
  if (!wi || !check_wi(*wi, error)) return fail(kBadArguments, error);
  const auto wo = direction_option("--wo", a.wo, error);
  if (!wo) return fail(kBadArguments, error);
  if (!(a.half_angle >= 0.0 && a.half_angle < 90.0))
    return fail(kBadArguments, "--half-angle must be in [0, 90) degrees");
  if (!(a.source_half_angle >= 0.0 && a.source_half_angle < 90.0))
    return fail(kBadArguments, "--source-half-angle must be in [0, 90) degrees");
  if (!(a.tolerance > 0.0 && a.tolerance < 1.0))
    return fail(kBadArguments, "--tolerance must be in (0, 1)");
  ga::ApertureOptions options;
  options.detector_half_angle = a.half_angle * kDeg;
  options.source_half_angle = a.source_half_angle * kDeg;
  options.tolerance = a.tolerance;
  const auto avg = ga::aperture_average(*model, *wi, *wo, o.eta_i, o.eta_t, options);
  print_number(avg.value);
  std::printf(",%d\n", avg.evaluations);
  if (!avg.converged)
    std::cerr << "gonioctl: warning: the quadrature did not reach --tolerance " << a.tolerance
              << " within its evaluation budget (error estimate " << avg.error_estimate << ")\n";
  return 0;
}

}  // namespace

int run_reference_report();  // report.cpp

void add_physics_commands(CLI::App& app, int& exit_code_out) {
  int* exit_code = &exit_code_out;
  static ModelOptions eval_o, sample_o, albedo_o, aperture_o;
  static SampleOptions sample_s;
  static AlbedoCli albedo_a;
  static ApertureCli aperture_a;

  auto* eval = app.add_subcommand("eval", "BSDF f_s in 1/sr for each ix,iy,iz,ox,oy,oz line on stdin");
  add_model_options(eval, eval_o);
  eval->callback([exit_code] { *exit_code = run_eval(eval_o); });

  auto* sample = app.add_subcommand("sample", "importance-sample outgoing directions: ox,oy,oz,weight,pdf");
  add_model_options(sample, sample_o);
  sample->add_option("--wi", sample_s.wi, "direction toward the source, x,y,z")->required();
  sample->add_option("--count", sample_s.count, "number of draws")->check(CLI::Range(1L, 100000000L));
  sample->add_option("--seed", sample_s.seed, "random seed");
  sample->add_option("--method", sample_s.method, "walter | walter-widened | visible")
      ->check(CLI::IsMember({"walter", "walter-widened", "visible"}));
  sample->callback([exit_code] { *exit_code = run_sample(sample_o, sample_s); });

  auto* albedo = app.add_subcommand("albedo", "cosine-weighted reflectance and transmittance: R,T");
  add_model_options(albedo, albedo_o);
  albedo->add_option("--theta-i", albedo_a.theta_i, "incidence angle in degrees, in the eta-i medium")->required();
  albedo->add_flag("--multiple-scattering", albedo_a.multiple_scattering,
                   "R,T of the random walk on the Smith microsurface (single and multiple scattering)");
  albedo->add_option("--samples", albedo_a.samples, "random walks (with --multiple-scattering)")
      ->check(CLI::Range(1L, 1000000000L));
  albedo->add_option("--seed", albedo_a.seed, "random seed (with --multiple-scattering)");
  albedo->add_flag("--verbose", albedo_a.verbose,
                   "with --multiple-scattering: R,T,sigma_R,sigma_T,R_single,T_single,mean_bounces");
  albedo->callback([exit_code] { *exit_code = run_albedo(albedo_o, albedo_a); });

  auto* aperture = app.add_subcommand("aperture", "BSDF averaged over the detector cone: value,evaluations");
  add_model_options(aperture, aperture_o);
  aperture->add_option("--wi", aperture_a.wi, "direction toward the source, x,y,z")->required();
  aperture->add_option("--wo", aperture_a.wo, "direction toward the detector, x,y,z")->required();
  aperture->add_option("--half-angle", aperture_a.half_angle, "detector cone half-angle, degrees")->required();
  aperture->add_option("--source-half-angle", aperture_a.source_half_angle, "source divergence half-angle, degrees");
  aperture->add_option("--tolerance", aperture_a.tolerance, "relative accuracy asked of the quadrature");
  aperture->callback([exit_code] { *exit_code = run_aperture(aperture_o, aperture_a); });

  auto* report = app.add_subcommand("report", "the reference report: physics.md's values recomputed");
  report->callback([exit_code] { *exit_code = run_reference_report(); });
}

}  // namespace gonio::cli
