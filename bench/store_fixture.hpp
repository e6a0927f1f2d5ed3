#pragma once
// What the store benchmarks commit into: one run of `points` planned points, started, so that
// commit_sample is allowed (bench_perf's storage rate, bench_store_scale's commit rate).

#include <cstdint>

#include "gonio/daemon/store.hpp"

namespace gonio::bench {

inline std::int64_t start_bench_run(daemon::Store& store, int points) {
  daemon::NewRun run;
  run.plan_name = "bench";
  run.plan_toml = "# bench";
  run.rig_toml = "# bench";
  run.sample_json = "{}";
  run.software_version = "bench";
  for (int k = 0; k < points; ++k) {
    daemon::PlannedPoint p;
    p.index = k;
    p.theta_o = k * 0.01;
    p.lit_from = "air";
    p.side = "transmission";
    p.axes_json = R"({"detector":180.0,"sample":0.0})";
    run.points.push_back(p);
  }
  const std::int64_t id = store.create_run(run);
  store.transition(id, daemon::RunTransition::start, "");
  return id;
}

}  // namespace gonio::bench
