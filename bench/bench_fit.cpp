// The fitting stage against a peer (issue 6, "Error against run time"): the same log-space
// residuals, point model, GGX + Beckmann + Phong, the same starts, bounds and Cauchy loss, fitted
// by gonio::analysis::fit (Ceres, automatic derivatives) and by scipy.optimize.least_squares
// (bench/fit_scipy.py, finite-difference Jacobian) on the same 1000 samples, which this program
// writes to a CSV. Prints the final cost and alpha of each model side by side and the time ratio.
// Timing: wall (std::chrono::steady_clock / time.perf_counter) and process CPU time (std::clock /
// time.process_time, the fairer number on a shared machine) around the whole three-model fit
// (median of repeats here; one run in Python, CSV loading excluded); both on one thread. Also
// the same fit with the three models on three threads (fit_model per model: they share nothing),
// the wall time on the machine's cores against scipy's single thread, CPU time again the fair one.
// The data are written to the CSV first and both programs read the same values (17 digits).
//
// usage: bench_fit [CSV path (default /tmp/gonio_bench_fit.csv)] [repeats (default 5)]
//                  [starts per model (default 7: FitOptions' default), the same for scipy]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <ctime>
#include <filesystem>
#include <map>
#include <numbers>
#include <random>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include "gonio/analysis/fit.hpp"

namespace {

namespace ga = gonio::analysis;
using Clock = std::chrono::steady_clock;
constexpr double kDeg = std::numbers::pi / 180.0;

// 1000 usable samples: light from air at 0/30/60/80 deg, detector in the glass at theta_t in
// [-85, 85] deg and azimuth 0 or 45 deg, GGX 0.394 truth with 3 % log-normal noise.
std::vector<ga::MeasuredSample> make_data(std::size_t count) {
  const ga::Microfacet<double> truth{ga::Distribution::ggx, 0.394};
  std::mt19937 rng(2007);
  std::normal_distribution<double> normal(0.0, 1.0);
  std::vector<ga::MeasuredSample> usable;
  for (double inc : {0.0, 30.0, 60.0, 80.0})
    for (double phi : {0.0, 45.0})
      for (double t = -85.0; t <= 85.0; t += 0.25) {
        ga::MeasuredSample s;
        s.wi = {std::sin(inc * kDeg), 0.0, std::cos(inc * kDeg)};
        s.wo = {-std::sin(t * kDeg) * std::cos(phi * kDeg), -std::sin(t * kDeg) * std::sin(phi * kDeg),
                -std::cos(t * kDeg)};
        s.incidence = inc * kDeg;
        const double f = ga::bsdf(truth, s.wi, s.wo, s.eta_i, s.eta_t);
        if (!(f > 1e-6)) continue;  // under a realistic floor: not a measurement
        s.value = f * std::exp(0.03 * normal(rng));
        s.sigma = 0.03 * s.value;
        usable.push_back(s);
      }
  std::vector<ga::MeasuredSample> out;
  for (std::size_t k = 0; k < count; ++k) out.push_back(usable[k * usable.size() / count]);
  return out;
}

void write_csv(const std::string& path, const std::vector<ga::MeasuredSample>& data) {
  std::FILE* f = std::fopen(path.c_str(), "w");
  if (f == nullptr) {
    std::fprintf(stderr, "bench_fit: cannot write %s\n", path.c_str());
    std::exit(1);
  }
  std::fprintf(f, "wix,wiy,wiz,wox,woy,woz,eta_i,eta_t,value,sigma\n");
  for (const auto& s : data)
    std::fprintf(f, "%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g,%.17g\n", s.wi.x,
                 s.wi.y, s.wi.z, s.wo.x, s.wo.y, s.wo.z, s.eta_i, s.eta_t, s.value, s.sigma);
  std::fclose(f);
}

struct PeerResult {
  double alpha = 0, cost = 0, seconds = 0;
  long evaluations = 0;
};

}  // namespace

int main(int argc, char** argv) {
  const std::string csv = argc > 1 ? argv[1] : "/tmp/gonio_bench_fit.csv";
  const int repeats = argc > 2 ? std::max(1, std::atoi(argv[2])) : 5;
  const int starts = argc > 3 ? std::max(1, std::atoi(argv[3])) : ga::FitOptions{}.starts;
  const auto data = make_data(1000);
  write_csv(csv, data);

  ga::FitOptions options;
  options.selection = ga::FitOptions::Selection::all;
  options.loss = ga::LossKind::cauchy;
  options.loss_scale = 3.0;
  options.starts = starts;

  std::vector<double> walls, cpus;
  ga::FitReport report;
  for (int k = 0; k < repeats; ++k) {
    const auto t0 = Clock::now();
    const std::clock_t c0 = std::clock();
    report = ga::fit(data, options);
    cpus.push_back(static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC);
    walls.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
  }
  std::sort(walls.begin(), walls.end());
  std::sort(cpus.begin(), cpus.end());
  const double ceres_wall = walls[walls.size() / 2];
  const double ceres_cpu = cpus[cpus.size() / 2];

  // The models on parallel threads: the same fit_model calls fit() makes, one thread each.
  const auto selected = ga::select_samples(data, options);
  std::vector<double> par_walls, par_cpus;
  std::vector<ga::ModelFit> parallel(options.models.size());
  for (int k = 0; k < repeats; ++k) {
    const auto t0 = Clock::now();
    const std::clock_t c0 = std::clock();
    std::vector<std::thread> threads;
    for (std::size_t m = 0; m < options.models.size(); ++m)
      threads.emplace_back([&, m] { parallel[m] = ga::fit_model(selected, options.models[m], options); });
    for (auto& t : threads) t.join();
    par_cpus.push_back(static_cast<double>(std::clock() - c0) / CLOCKS_PER_SEC);
    par_walls.push_back(std::chrono::duration<double>(Clock::now() - t0).count());
  }
  std::sort(par_walls.begin(), par_walls.end());
  std::sort(par_cpus.begin(), par_cpus.end());
  const double par_wall = par_walls[par_walls.size() / 2];
  const double par_cpu = par_cpus[par_cpus.size() / 2];
  if (report.refusal) {
    std::fprintf(stderr, "bench_fit: fit refused: %s\n", report.refusal->c_str());
    return 1;
  }

  // The same models, bounds and starts for the peer.
  std::ostringstream cmd;
  cmd.precision(17);  // bounds and starts to the last bit: the peer starts where Ceres does
  const auto script = std::filesystem::path(__FILE__).parent_path() / "fit_scipy.py";
  // One thread for the peer too (Ceres runs on one).
  cmd << "OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1 /usr/bin/python3 " << script.string() << " " << csv << " " << options.loss_scale;
  for (ga::Distribution d : options.models) {
    const bool phong = d == ga::Distribution::phong;
    const double lo =
        phong ? std::max(options.phong_min_exponent, ga::phong_from_beckmann(options.alpha_max))
              : options.alpha_min;
    const double hi = phong ? ga::phong_from_beckmann(options.alpha_min) : options.alpha_max;
    cmd << " " << ga::to_string(d) << ":" << lo << ":" << hi << ":";
    const auto values = ga::start_values(d, options);
    for (std::size_t k = 0; k < values.size(); ++k) cmd << (k ? "," : "") << values[k];
  }
  std::map<std::string, PeerResult> peer;
  double peer_total = 0.0, peer_cpu = 0.0;
  std::FILE* pipe = popen(cmd.str().c_str(), "r");
  if (pipe == nullptr) {
    std::fprintf(stderr, "bench_fit: cannot run %s\n", cmd.str().c_str());
    return 1;
  }
  char line[512];
  while (std::fgets(line, sizeof line, pipe) != nullptr) {
    char model[32];
    PeerResult r;
    if (std::sscanf(line, "RESULT %31s %lf %lf %lf %ld", model, &r.alpha, &r.cost, &r.seconds,
                    &r.evaluations) == 5)
      peer[model] = r;
    std::sscanf(line, "TOTAL %lf %lf", &peer_total, &peer_cpu);
  }
  const int status = pclose(pipe);
  if (status != 0 || peer.size() != options.models.size()) {
    std::fprintf(stderr, "bench_fit: the scipy peer failed (status %d): %s\n", status,
                 cmd.str().c_str());
    return 1;
  }

  std::printf("Fit of %zu samples (GGX 0.394 truth, 3 %% noise, 0/30/60/80 deg, point model, "
              "Cauchy 3, %d starts per model)\n",
              data.size(), options.starts);
  std::printf("%-9s %12s %16s %10s %8s | %12s %16s %10s %8s | %s\n", "model", "ceres alpha",
              "ceres cost", "solver ms", "iters", "scipy alpha", "scipy cost", "ms", "nfev",
              "cost ceres - scipy");
  bool equal_or_lower = true;
  for (std::size_t k = 0; k < report.fits.size(); ++k) {
    const auto& f = report.fits[k];
    const auto& p = peer[ga::to_string(f.distribution)];
    // Equal within the round-off of a sum of 1000 terms.
    const bool not_higher = f.cost <= p.cost * (1.0 + 1e-10) + 1e-12;
    equal_or_lower = equal_or_lower && not_higher;
    std::printf("%-9s %12.6g %16.10g %10.2f %8d | %12.6g %16.10g %10.2f %8ld | %+.3e%s%s\n",
                ga::to_string(f.distribution).c_str(), f.alpha, f.cost, 1e3 * f.time_seconds,
                f.iterations_total, p.alpha, p.cost, 1e3 * p.seconds, p.evaluations,
                f.cost - p.cost, not_higher ? "" : "  HIGHER",
                f.ok ? "" : "  (ceres refused)");
    if (parallel[k].alpha != f.alpha)
      std::printf("          (threaded fit_model alpha %.9g differs from fit()'s)\n", parallel[k].alpha);
  }
  std::printf("three-model fit, wall: ceres %.2f ms (median of %d, one thread), scipy %.2f ms; "
              "ratio scipy/ceres %.1fx\n",
              1e3 * ceres_wall, repeats, 1e3 * peer_total, peer_total / ceres_wall);
  std::printf("three-model fit, process CPU: ceres %.2f ms, scipy %.2f ms; ratio scipy/ceres %.1fx\n",
              1e3 * ceres_cpu, 1e3 * peer_cpu, peer_cpu / ceres_cpu);
  std::printf("three models on %zu threads (%u cores): wall %.2f ms, CPU %.2f ms; ratio scipy wall / "
              "ceres wall %.1fx\n",
              options.models.size(), std::thread::hardware_concurrency(), 1e3 * par_wall, 1e3 * par_cpu,
              peer_total / par_wall);
  std::printf("final cost: ceres %s scipy's for every model\n", equal_or_lower ? "equal to or lower than" : "HIGHER than");
  std::printf("best model (AIC): %s; %s\n",
              report.best ? ga::to_string(*report.best).c_str() : "none", report.comparison.c_str());
  return 0;
}
