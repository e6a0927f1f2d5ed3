// The rig file's [simulator] table (docs/rig-file.md): how the simulated rig misbehaves and which
// sample it plays. Only gonio-sim reads it: parse_rig accepts the table without reading it, so
// goniod does not validate what it does not use, and gonio-sim validates it at its start with the
// same reader and message format (FILE:LINE:COL: what is wrong (what to do)).
#pragma once

#include <optional>
#include <string>
#include <string_view>

#include "gonio/protocol/rig.hpp"

namespace gonio::sim {

enum class SampleModel { ggx, beckmann, phong };
const char* to_string(SampleModel value);  // "ggx" | "beckmann" | "phong"
std::optional<SampleModel> sample_model_from_string(std::string_view name);

struct SimulatorConfig {
  double source_power = 1.0e-3;   // amperes the detector reads looking straight into the beam
  double source_drift = 0.0;      // fractional change of source power per rig hour
  double dark_current = 2.0e-12;  // amperes
  double read_noise = 5.0e-13;    // amperes rms per reading
  bool shot_noise = true;
  double relative_noise = 0.002;  // source flicker, fraction rms per reading
  double encoder_noise = 0.0;     // radians rms
  double following_error = 0.0;   // radians rms while moving
  int rtu_baud = 115200;          // byte timing of simulated RTU lines
  // The simulated sample (the ground truth); gonio-sim's --sample-model/--alpha/--eta/--lit-from
  // override these. eta defaults to [sample] index, lit_from to [sample] lit_from.
  SampleModel model = SampleModel::ggx;
  double alpha = 0.394;
  std::optional<double> eta;
  std::optional<protocol::LitFrom> lit_from;
  bool operator==(const SimulatorConfig&) const = default;
};

// Reads [simulator] from the text of a rig file (the defaults when the table is absent) and checks
// it; every other table is parse_rig's. Throws protocol::RigError naming FILE:LINE:COL.
SimulatorConfig parse_simulator_config(std::string_view rig_text, const std::string& source_name);
SimulatorConfig load_simulator_config(const std::string& rig_path);

// The table as parse_simulator_config reads it back, "[simulator]" header first: what gonio-sim's
// --write-rig appends to protocol::to_toml(rig), which has no [simulator] of its own.
std::string to_toml(const SimulatorConfig& config);

}  // namespace gonio::sim
