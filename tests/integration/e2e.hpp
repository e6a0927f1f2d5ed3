// Shared checks of the end-to-end tests: plans from plans/, submitting, the samples of a run, and
// the soft-limit audit of a gonio-sim command log.
#pragma once

#include <gtest/gtest.h>

#include <cstdint>
#include <map>
#include <string>
#include <vector>

#include "gonio/protocol/rig.hpp"
#include "rig_harness.hpp"

namespace gonio::test {

inline std::string plan_text(const std::string& name) {
  return read_text_file(std::string(GONIO_SOURCE_DIR) + "/plans/" + name);
}

// POST /v1/runs; returns the run id (0 and a test failure if refused).
inline std::int64_t submit(SimulatedRig& rig, const std::string& plan_toml, const std::string& name = "plan.toml") {
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", plan_toml}, {"plan_name", name}});
  EXPECT_EQ(status, 201) << body.dump();
  if (status != 201) return 0;
  return body.at("id").get<std::int64_t>();
}

// Every stored sample of the run: each page of GET /v1/runs/{id}/samples, following `next`.
inline nlohmann::json samples(const SimulatedRig& rig, std::int64_t run) {
  nlohmann::json all = nlohmann::json::array();
  std::string path = "/v1/runs/" + std::to_string(run) + "/samples";
  for (;;) {
    auto [status, body] = rig.get(path);
    EXPECT_EQ(status, 200) << body.dump();
    if (status != 200) return nlohmann::json::array();
    for (const auto& s : body.at("samples")) all.push_back(s);
    if (!body.contains("next") || !body["next"].is_number_integer()) return all;
    path = "/v1/runs/" + std::to_string(run) + "/samples?after=" + std::to_string(body["next"].get<std::int64_t>());
  }
}

// Move targets in the command log outside their axis's soft limits (axes matched by unit), each
// described; `moves` counts the move lines checked.
inline std::vector<std::string> soft_limit_violations(const SimulatedRig& rig, int* moves = nullptr) {
  const protocol::Rig config = protocol::load_rig(rig.rig_file());
  std::map<int, protocol::AxisConfig> by_unit;
  for (const auto& a : config.axes) by_unit[a.unit] = a;
  std::vector<std::string> out;
  int n = 0;
  const double deg = 180.0 / 3.14159265358979323846;  // soft limits are radians, the log degrees
  for (const CommandLogRow& row : read_command_log(rig.command_log())) {
    if (row.kind != "move") continue;
    ++n;
    const auto it = by_unit.find(row.unit);
    if (it == by_unit.end()) {
      out.push_back("command to unknown unit " + std::to_string(row.unit));
      continue;
    }
    const auto& limits = it->second.soft_limits;
    if (row.target_deg < limits.min * deg - 1e-6 || row.target_deg > limits.max * deg + 1e-6)
      out.push_back(row.axis + " to " + std::to_string(row.target_deg) + " deg at rig time " +
                    std::to_string(row.rig_time));
  }
  if (moves) *moves = n;
  return out;
}

inline void expect_within_soft_limits(const SimulatedRig& rig) {
  int moves = 0;
  const auto bad = soft_limit_violations(rig, &moves);
  EXPECT_TRUE(bad.empty()) << bad.size() << " targets beyond a soft limit, first: " << bad.front();
  EXPECT_GT(moves, 0) << "no move was logged";
  ::testing::Test::RecordProperty("moves_checked", moves);
}

inline int move_count(const SimulatedRig& rig) {
  int moves = 0;
  for (const CommandLogRow& row : read_command_log(rig.command_log()))
    if (row.kind == "move" || row.kind == "home") ++moves;
  return moves;
}

}  // namespace gonio::test
