// gonio-sim's [simulator] table (simulators/include/gonio/sim/sim_config.hpp): read from the rig
// file with the one TOML reader, refused with FILE:LINE:COL, and written back after to_toml's text
// so a rig file gonio-sim writes plays the same simulated rig when read again.
#include "gonio/sim/sim_config.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <fstream>
#include <numbers>
#include <sstream>
#include <string>

#include "gonio/protocol/rig.hpp"

namespace gp = gonio::protocol;
namespace gs = gonio::sim;

namespace {

constexpr double kDeg = std::numbers::pi / 180.0;
const std::string kExample = std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml";

std::string example_text() {
  std::ifstream in(kExample);
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

std::string replaced(std::string text, const std::string& from, const std::string& to) {
  const auto at = text.find(from);
  EXPECT_NE(at, std::string::npos) << from;
  if (at != std::string::npos) text.replace(at, from.size(), to);
  return text;
}

int line_of(const std::string& text, const std::string& needle) {
  const auto at = text.find(needle);
  return 1 + static_cast<int>(std::count(text.begin(), text.begin() + static_cast<long>(at), '\n'));
}

}  // namespace

TEST(SimulatorConfig, TheExampleTableInSI) {
  const gs::SimulatorConfig sim = gs::load_simulator_config(kExample);
  EXPECT_DOUBLE_EQ(sim.source_power, 1e-3);
  EXPECT_DOUBLE_EQ(sim.dark_current, 2e-12);
  EXPECT_DOUBLE_EQ(sim.encoder_noise, 0.0005 * kDeg);
  EXPECT_DOUBLE_EQ(sim.following_error, 0.002 * kDeg);
  EXPECT_EQ(sim.rtu_baud, 115200);
  EXPECT_EQ(sim.model, gs::SampleModel::ggx);
  EXPECT_FALSE(sim.eta.has_value());
  EXPECT_FALSE(sim.lit_from.has_value());
  // No table: the defaults.
  const std::string text = example_text();
  EXPECT_EQ(gs::parse_simulator_config(text.substr(0, text.find("\n# Read by gonio-sim only")), "no-sim.toml"),
            gs::SimulatorConfig{});
}

TEST(SimulatorConfig, EveryValueSurvivesTheWrittenRigFile) {
  std::string text = replaced(example_text(), "relative_noise = 0.002",
                              "relative_noise = 0.003\nmodel = \"beckmann\"\nalpha = 0.023\neta = 1.5\nlit_from = \"glass\"");
  text = replaced(text, "shot_noise = true", "shot_noise = false");
  const gs::SimulatorConfig sim = gs::parse_simulator_config(text, "full.toml");
  EXPECT_EQ(sim.model, gs::SampleModel::beckmann);
  EXPECT_EQ(sim.eta, 1.5);
  EXPECT_EQ(sim.lit_from, gp::LitFrom::glass);
  EXPECT_FALSE(sim.shot_noise);
  // What gonio-sim's --write-rig writes: the rig goniod reads, then this table.
  const std::string written = gp::to_toml(gp::parse_rig(text, "full.toml")) + "\n" + gs::to_toml(sim);
  EXPECT_EQ(gs::parse_simulator_config(written, "written.toml"), sim);
  EXPECT_NO_THROW(gp::parse_rig(written, "written.toml"));
}

TEST(SimulatorConfig, BadValuesAreRefusedAtTheirPlace) {
  struct Case {
    std::string from, to, words;
  };
  const Case cases[] = {
      {"source_power = 1.0e-3", "sourse_power = 1.0e-3", "unknown key 'sourse_power' in [simulator] (did you mean 'source_power'?"},
      {"source_power = 1.0e-3", "source_power = 0.0", "source_power = 0.0 in [simulator] must be positive (give a value > 0 amperes)"},
      {"rtu_baud = 115200", "rtu_baud = 115200.0", "rtu_baud in [simulator] is a float, expected an integer"},
      {"shot_noise = true", "shot_noise = true\nmodel = \"lambert\"", "model = \"lambert\" in [simulator] is not one of ggx | beckmann | phong"},
      {"shot_noise = true", "shot_noise = true\neta = 0.9", "eta = 0.9 in [simulator] must be >= 1 (give a value >= 1 (the simulated sample's index))"},
  };
  for (const Case& c : cases) {
    const std::string text = replaced(example_text(), c.from, c.to);
    const std::string needle = c.to.substr(c.to.rfind('\n') + 1);
    try {
      gs::parse_simulator_config(text, "bad.toml");
      ADD_FAILURE() << "accepted: " << c.to;
    } catch (const gp::RigError& error) {
      EXPECT_EQ(error.line(), line_of(text, needle)) << error.what();
      EXPECT_EQ(std::string(error.what()).rfind("bad.toml:" + std::to_string(line_of(text, needle)) + ":", 0), 0u)
          << error.what();
      EXPECT_NE(std::string(error.what()).find(c.words), std::string::npos) << error.what();
    }
    // goniod's parser does not read the table, so it accepts the same file.
    EXPECT_NO_THROW(gp::parse_rig(text, "bad.toml")) << c.to;
  }
}

TEST(SimulatorConfig, SampleModelNames) {
  for (gs::SampleModel model : {gs::SampleModel::ggx, gs::SampleModel::beckmann, gs::SampleModel::phong})
    EXPECT_EQ(gs::sample_model_from_string(gs::to_string(model)), model);
  EXPECT_EQ(gs::sample_model_from_string("lambert"), std::nullopt);
}
