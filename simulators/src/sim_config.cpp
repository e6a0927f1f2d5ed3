// The [simulator] table of the rig file (sim_config.hpp), on the one TOML reader.
#include "gonio/sim/sim_config.hpp"

#include <cstdio>
#include <cstdlib>
#include <numbers>
#include <sstream>

#include "gonio/protocol/toml_reader.hpp"

namespace gonio::sim {
namespace {

namespace gp = gonio::protocol;

constexpr double kDegree = std::numbers::pi / 180.0;

const gp::Names<SampleModel> kModels = {
    {"ggx", SampleModel::ggx}, {"beckmann", SampleModel::beckmann}, {"phong", SampleModel::phong}};
const gp::Names<gp::LitFrom> kLitFrom = {{"air", gp::LitFrom::air}, {"glass", gp::LitFrom::glass}};
const std::vector<std::string> kKeys = {"source_power",   "source_drift", "dark_current",    "read_noise", "shot_noise",
                                        "relative_noise", "encoder_noise", "following_error", "rtu_baud",  "model",
                                        "alpha",          "eta",           "lit_from"};

SimulatorConfig read(const gp::TomlTable& root) {
  SimulatorConfig sim;
  const auto in = root.table("simulator", kKeys);
  if (!in) return sim;
  sim.source_power = in->number("source_power", sim.source_power, gp::Range::positive("amperes"));
  sim.source_drift = in->number("source_drift", sim.source_drift);
  sim.dark_current = in->number("dark_current", sim.dark_current, gp::Range::non_negative("amperes"));
  sim.read_noise = in->number("read_noise", sim.read_noise, gp::Range::non_negative("amperes"));
  sim.shot_noise = in->boolean("shot_noise", sim.shot_noise);
  sim.relative_noise = in->number("relative_noise", sim.relative_noise, gp::Range::non_negative("(a fraction)"));
  sim.encoder_noise = in->number("encoder_noise", 0.0, gp::Range::non_negative("degrees")) * kDegree;
  sim.following_error = in->number("following_error", 0.0, gp::Range::non_negative("degrees")) * kDegree;
  sim.rtu_baud = static_cast<int>(in->integer("rtu_baud", sim.rtu_baud, gp::IntRange{1, 4'000'000}));
  sim.model = in->choice("model", kModels, SampleModel::ggx);
  sim.alpha = in->number("alpha", sim.alpha, gp::Range::positive("(the model's roughness)"));
  sim.eta = in->number("eta", gp::Range{.min = 1, .unit = "(the simulated sample's index)"});
  sim.lit_from = in->choice("lit_from", kLitFrom);
  return sim;
}

// Back to the file's units, rounded to 15 significant digits as protocol::to_toml does, so a
// conversion's last-bit artefact is written as the operator wrote it.
double degrees(double radians) {
  char buffer[32];
  std::snprintf(buffer, sizeof buffer, "%.15g", radians / kDegree);
  return std::strtod(buffer, nullptr);
}

}  // namespace

const char* to_string(SampleModel value) {
  for (const auto& [name, model] : kModels)
    if (model == value) return name.c_str();
  return "?";
}

std::optional<SampleModel> sample_model_from_string(std::string_view name) {
  for (const auto& [model_name, model] : kModels)
    if (model_name == name) return model;
  return std::nullopt;
}

SimulatorConfig parse_simulator_config(std::string_view rig_text, const std::string& source_name) {
  try {
    return read(gp::parse_toml(rig_text, source_name));
  } catch (const gp::TomlError& error) {
    throw gp::RigError(error);
  }
}

SimulatorConfig load_simulator_config(const std::string& rig_path) {
  std::string text;
  try {
    text = gp::read_toml_file(rig_path, "rig file");
  } catch (const gp::TomlError& error) {
    throw gp::RigError(error);
  }
  return parse_simulator_config(text, rig_path);
}

std::string to_toml(const SimulatorConfig& config) {
  using gp::format_number;
  std::ostringstream out;
  out << "[simulator]\n"
      << "source_power = " << format_number(config.source_power) << "\n"
      << "source_drift = " << format_number(config.source_drift) << "\n"
      << "dark_current = " << format_number(config.dark_current) << "\n"
      << "read_noise = " << format_number(config.read_noise) << "\n"
      << "shot_noise = " << (config.shot_noise ? "true" : "false") << "\n"
      << "relative_noise = " << format_number(config.relative_noise) << "\n"
      << "encoder_noise = " << format_number(degrees(config.encoder_noise)) << "\n"
      << "following_error = " << format_number(degrees(config.following_error)) << "\n"
      << "rtu_baud = " << config.rtu_baud << "\n"
      << "model = \"" << to_string(config.model) << "\"\n"
      << "alpha = " << format_number(config.alpha) << "\n";
  if (config.eta) out << "eta = " << format_number(*config.eta) << "\n";
  if (config.lit_from) out << "lit_from = \"" << gp::to_string(*config.lit_from) << "\"\n";
  return out.str();
}

}  // namespace gonio::sim
