// gonio-sim: the whole rig at the wire, from the rig file goniod reads (docs/rig-file.md).
//
//   gonio-sim --rig RIG.toml [--sample-model ggx|beckmann|phong --alpha A --eta N
//             --lit-from air|glass] [--multiple-scattering | --sample-mixture W:A,W:A |
//             --sample-table CSV] [--time-scale K] [--faults FILE] [--seed S]
//             [--command-log FILE] [--write-rig OUT.toml]
//
// Prints one JSON line on stdout when every endpoint is served, and one more when it stops on
// SIGINT/SIGTERM (status 0). Bad arguments, rig or fault files: a message on stderr, status 2;
// a rig that cannot be served (a fixed port in use): status 1.
// Initialise in dependency order, finalise in reverse; the signal handlers only set a flag
// (design.md example 8).
#include <signal.h>

#include <csignal>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <string>

#include <CLI/CLI.hpp>

#include "gonio/protocol/rig.hpp"
#include "gonio/sim/rig_sim.hpp"
#include "gonio/sim/sim_config.hpp"

namespace {

volatile std::sig_atomic_t stop_signal = 0;

extern "C" void on_stop_signal(int signal_number) { stop_signal = signal_number; }

constexpr int kBadUsage = 2;
constexpr int kFailure = 1;

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"gonio-sim: the simulated gonioreflectometer rig (Modbus axes, detector) from a rig file"};
  std::string rig_path, model_name, lit_from_name, faults_path, command_log_path, write_rig_path;
  std::string mixture_text, table_path;
  bool multiple_scattering = false;
  double alpha = 0, eta = 0, time_scale = 1.0;
  std::uint64_t seed = 1;
  app.add_option("--rig", rig_path, "the rig file (the one goniod reads)")->required()->check(CLI::ExistingFile);
  auto* model_option = app.add_option("--sample-model", model_name, "simulated sample: ggx | beckmann | phong")
                           ->check(CLI::IsMember({"ggx", "beckmann", "phong"}));
  auto* alpha_option =
      app.add_option("--alpha", alpha, "roughness (Phong: the exponent)")
          ->check(CLI::Validator(
              [](std::string& text) -> std::string {
                try {
                  if (std::stod(text) > 0) return "";
                } catch (const std::exception&) {
                }
                return "must be a positive number (the model's roughness, e.g. 0.394)";
              },
              "POSITIVE"));
  auto* eta_option = app.add_option("--eta", eta, "refractive index of the simulated sample")
                         ->check(CLI::Range(1.0, 10.0));
  auto* lit_option = app.add_option("--lit-from", lit_from_name, "the side the sample is meant to be lit from: air | glass")
                         ->check(CLI::IsMember({"air", "glass"}));
  auto* truth_group = app.add_option_group("sample truth", "what the sample is beyond one single-scattering model");
  truth_group->add_flag("--multiple-scattering", multiple_scattering,
                        "add the Smith microsurface's multiple scattering (random walk, Heitz et al. 2016)");
  truth_group->add_option("--sample-mixture", mixture_text,
                          "a mixture of roughnesses of the sample model: WEIGHT:ALPHA,WEIGHT:ALPHA (weights sum to 1)");
  truth_group->add_option("--sample-table", table_path, "a measured BSDF: a CSV from gonioctl export --format csv")
      ->check(CLI::ExistingFile);
  truth_group->require_option(0, 1);
  app.add_option("--time-scale", time_scale, "rig seconds per wall second (default 1)")
      ->check(CLI::Range(1e-3, 1e6));
  app.add_option("--faults", faults_path, "fault script (TOML, docs in simulators/include/gonio/sim/faults.hpp)")
      ->check(CLI::ExistingFile);
  app.add_option("--seed", seed, "seed of every noise source and probabilistic fault (default 1)");
  app.add_option("--command-log", command_log_path, "CSV log of every commanded axis target");
  app.add_option("--write-rig", write_rig_path, "write the rig file with the endpoints actually served");
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);  // prints the message and the usage hint on stderr
    return kBadUsage;
  }

  gonio::sim::RigSimOptions options;
  if (*model_option) options.model = gonio::sim::sample_model_from_string(model_name);
  if (*alpha_option) options.alpha = alpha;
  if (*eta_option) options.eta = eta;
  if (*lit_option) options.lit_from = gonio::protocol::lit_from_from_string(lit_from_name);
  options.time_scale = time_scale;
  options.faults_path = faults_path;
  options.seed = seed;
  options.command_log_path = command_log_path;
  options.truth.multiple_scattering = multiple_scattering;
  options.truth.table_path = table_path;
  try {
    if (!mixture_text.empty()) options.truth.mixture = gonio::sim::parse_mixture(mixture_text);
    if (const auto problem = options.truth.validate()) throw std::invalid_argument(*problem);
  } catch (const std::invalid_argument& e) {
    std::cerr << "gonio-sim: --sample-mixture: " << e.what() << "\n";
    return kBadUsage;
  }

  gonio::protocol::Rig rig;
  try {
    // One read of the file for both: what goniod reads, then gonio-sim's own [simulator].
    const std::string rig_text = gonio::protocol::read_toml_file(rig_path, "rig file");
    rig = gonio::protocol::parse_rig(rig_text, rig_path);
    options.simulator = gonio::sim::parse_simulator_config(rig_text, rig_path);
    // Checked here so a bad script is a usage error, not a failure to serve.
    if (!faults_path.empty()) (void)gonio::sim::FaultScript::load(faults_path, seed);
    if (!table_path.empty()) (void)gonio::sim::BsdfTable::load(table_path);
  } catch (const std::exception& e) {
    std::cerr << "gonio-sim: " << e.what() << "\n";
    return kBadUsage;
  }

  // Block the stop signals before any thread starts, so every server thread inherits the mask and
  // only sigsuspend below receives them.
  sigset_t stop_set, previous;
  sigemptyset(&stop_set);
  sigaddset(&stop_set, SIGINT);
  sigaddset(&stop_set, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_set, &previous);
  struct sigaction action = {};
  action.sa_handler = on_stop_signal;
  sigemptyset(&action.sa_mask);
  action.sa_flags = 0;  // no SA_RESTART
  sigaction(SIGINT, &action, nullptr);
  sigaction(SIGTERM, &action, nullptr);
  std::signal(SIGPIPE, SIG_IGN);  // a client that hangs up must not kill the rig

  std::unique_ptr<gonio::sim::RigSim> sim;
  try {
    sim = std::make_unique<gonio::sim::RigSim>(rig, options);
  } catch (const std::invalid_argument& e) {
    std::cerr << "gonio-sim: " << rig_path << ": " << e.what() << "\n";
    return kBadUsage;
  } catch (const std::exception& e) {
    // Could not serve (a fixed port in use, no ptys): not the caller's arguments.
    std::cerr << "gonio-sim: cannot start the simulated rig: " << e.what() << "\n";
    return kFailure;
  }

  if (!write_rig_path.empty()) {
    std::ofstream out(write_rig_path, std::ios::trunc);
    // to_toml writes what goniod reads; the [simulator] table follows, so a gonio-sim restarted
    // on this file (the tests' restart_sim) plays the same rig.
    out << gonio::protocol::to_toml(sim->served_rig()) << "\n" << gonio::sim::to_toml(sim->simulator());
    if (!out.flush()) {
      std::cerr << "gonio-sim: cannot write " << write_rig_path << " (check the folder and permissions)\n";
      sim->stop();
      return kFailure;
    }
  }

  nlohmann::json ready = sim->ready_json();
  if (!write_rig_path.empty()) ready["rig_file"] = write_rig_path;
  std::cout << ready.dump() << std::endl;

  sigset_t wait_set = previous;
  sigdelset(&wait_set, SIGINT);
  sigdelset(&wait_set, SIGTERM);
  while (stop_signal == 0) sigsuspend(&wait_set);

  sim->stop();
  nlohmann::json final_line = sim->final_json();
  final_line["signal"] = stop_signal == SIGINT ? "SIGINT" : "SIGTERM";
  std::cout << final_line.dump() << std::endl;
  sim.reset();
  return 0;
}
