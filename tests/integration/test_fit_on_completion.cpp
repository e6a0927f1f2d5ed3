// Issue 6, "driven by goniod": a plan with a [fit] table is fitted by goniod's fitter when its run
// completes. The stored fit carries the plan's settings (models, incidence, point model), the
// live event stream shows "fit" events (started, then done with the best model and its alpha,
// matching the stored report), and a plan without [fit] gets no fit. A fit owed when goniod
// stopped is run when it starts again, and a settled one is not repeated.
#include <gtest/gtest.h>
#include <httplib.h>

#include <chrono>
#include <string>
#include <vector>

#include "e2e.hpp"
#include "gonio/daemon/store.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;

// Reads /v1/events?after=0 (Server-Sent Events) until an event of `kind` for `run` whose
// data.state is `state` arrives; returns every event of that kind for the run seen by then.
std::vector<json> stream_until(const SimulatedRig& rig, std::int64_t run, const std::string& kind,
                               const std::string& state) {
  httplib::Client client(rig.url());
  client.set_read_timeout(60);  // a keep-alive comment comes every second while nothing happens
  std::string buffer;
  std::vector<json> seen;
  bool found = false;
  // Keep-alive comments keep the stream open for ever: a deadline ends a wait for what never comes.
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(90);
  client.Get("/v1/events?after=0", [&](const char* data, size_t length) {
    buffer.append(data, length);
    size_t end;
    while ((end = buffer.find("\n\n")) != std::string::npos) {
      const std::string frame = buffer.substr(0, end);
      buffer.erase(0, end + 2);
      const size_t at = frame.find("data: ");
      if (at == std::string::npos) continue;
      const json e = json::parse(frame.substr(at + 6), nullptr, false);
      if (e.is_discarded() || e.value("kind", "") != kind || e.value("run_id", 0) != run) continue;
      seen.push_back(e);
      if (e["data"].value("state", "") == state) found = true;
    }
    return !found && std::chrono::steady_clock::now() < deadline;  // false ends the stream
  });
  EXPECT_TRUE(found) << "no '" << kind << "' event with state " << state << " for run " << run;
  return seen;
}

TEST(FitOnCompletion, APlanWithAFitTableIsFittedWhenItsRunCompletes) {
  SimulatedRig rig;
  const std::string plain = plan_text("quick-normal.toml");
  // First a run without [fit]: the fitter is one queue, so once the second run's fit is done
  // this run's completion has long been handled.
  const std::int64_t without = submit(rig, plain, "quick-normal.toml");
  ASSERT_GT(without, 0);
  rig.wait_for_run_state(without, {"completed"}, 60);

  const std::string with_fit = plain + "\n[fit]\nmodels = [\"ggx\", \"beckmann\"]\nincidence = [0.0]\npoint_model = true\n";
  const std::int64_t run = submit(rig, with_fit, "quick-normal-fit.toml");
  ASSERT_GT(run, 0);
  rig.wait_for_run_state(run, {"completed", "failed", "suspended"}, 60);
  ASSERT_EQ(rig.get("/v1/runs/" + std::to_string(run)).second.value("state", ""), "completed");

  const auto events = stream_until(rig, run, "fit", "done");
  ASSERT_GE(events.size(), 2u);
  EXPECT_EQ(events.front()["data"].value("state", ""), "started") << events.front().dump();
  EXPECT_EQ(events.front()["data"].value("origin", ""), "plan") << events.front().dump();
  const json done = events.back();
  EXPECT_EQ(done["data"].value("origin", ""), "plan") << done.dump();

  auto [st, fits] = rig.get("/v1/runs/" + std::to_string(run) + "/fits");
  ASSERT_EQ(st, 200) << fits.dump();
  ASSERT_EQ(fits.at("fits").size(), 1u) << fits.dump();
  const json fit = fits["fits"][0];
  EXPECT_EQ(done["data"].value("fit_id", 0), fit.value("id", -1)) << done.dump();
  // The plan's settings, stored with the fit.
  const json& settings = fit.at("settings");
  EXPECT_EQ(settings.at("models"), json({"ggx", "beckmann"})) << settings.dump();
  EXPECT_EQ(settings.value("aperture", ""), "point") << settings.dump();
  EXPECT_EQ(settings.value("selection", ""), "incidence") << settings.dump();
  EXPECT_DOUBLE_EQ(settings.value("incidence", -1.0), 0.0) << settings.dump();
  // The event names the stored report's best model and its alpha.
  const json& report = fit.at("report");
  ASSERT_TRUE(report.at("best").is_string()) << report.dump();
  EXPECT_EQ(done["data"].value("best", ""), report["best"].get<std::string>()) << done.dump();
  double alpha = 0;
  for (const auto& f : report.at("fits"))
    if (f.value("model", "") == report["best"].get<std::string>()) alpha = f.value("alpha", 0.0);
  EXPECT_DOUBLE_EQ(done["data"].value("alpha", -1.0), alpha) << done.dump();
  EXPECT_NE(done.value("message", "").find(report["best"].get<std::string>()), std::string::npos) << done.dump();
  // gonio-sim's ground glass is GGX 0.394: the point-value fit lands on it (0.3943; the 0.5 deg
  // cone biases so wide a lobe by well under 1 %).
  EXPECT_NEAR(alpha, rig.options().alpha, 0.02 * rig.options().alpha) << report.dump();
  // The event is also in the run's stored history.
  bool stored = false;
  auto [st_e, history] = rig.get("/v1/runs/" + std::to_string(run) + "/events");
  for (const auto& e : history.at("events")) stored = stored || (e.value("kind", "") == "fit" && e["data"].value("state", "") == "done");
  EXPECT_TRUE(stored) << "the fit event was not stored with the run";
  // No [fit]: no fit.
  EXPECT_TRUE(rig.get("/v1/runs/" + std::to_string(without) + "/fits").second.at("fits").empty());
  std::printf("run %lld fitted on completion: best %s, alpha %.4f (truth %.3f)\n", static_cast<long long>(run),
              report["best"].get<std::string>().c_str(), alpha, rig.options().alpha);
}

// Issue 17: a truth none of the models is. gonio-sim plays a mixture of two GGX roughnesses, 0.15
// and 0.6 in equal parts; the fit still names a best model, but says that none describes the
// data: chi2/dof far from 1, and p-values that refuse every model.
TEST(FitOnCompletion, AMixedRoughnessIsDescribedByNoSingleModel) {
  RigOptions options;
  options.sim_args = {"--sample-mixture", "0.5:0.15,0.5:0.6"};
  SimulatedRig rig(options);
  EXPECT_EQ(rig.sim_ready()["sample"]["truth"].value("kind", ""), "mixture") << rig.sim_ready().dump();
  const std::string plan =
      plan_text("quick-normal.toml") + "\n[fit]\nmodels = [\"ggx\", \"beckmann\"]\nincidence = [0.0]\npoint_model = true\n";
  const std::int64_t run = submit(rig, plan, "quick-normal-mixture.toml");
  ASSERT_GT(run, 0);
  rig.wait_for_run_state(run, {"completed", "failed", "suspended"}, 60);
  ASSERT_EQ(rig.get("/v1/runs/" + std::to_string(run)).second.value("state", ""), "completed");
  (void)stream_until(rig, run, "fit", "done");
  const json fits = rig.get("/v1/runs/" + std::to_string(run) + "/fits").second;
  ASSERT_EQ(fits.at("fits").size(), 1u) << fits.dump();
  const json& report = fits["fits"][0].at("report");
  EXPECT_FALSE(report.value("any_describes_data", true)) << report.dump();
  for (const auto& f : report.at("fits")) {
    EXPECT_FALSE(f.value("describes_data", true)) << f.dump();
    EXPECT_GT(f.value("reduced_chi2", 0.0), 3.0) << f.dump();
  }
  std::printf("mixture 0.15/0.6: best %s, %s\n", report.value("best", "?").c_str(), report.value("goodness", "").c_str());
}

// goniod stopped (or was killed) after a run completed but before its plan's [fit] ran: the next
// goniod on that database runs it; once it is done, further restarts leave it alone.
TEST(FitOnCompletion, AFitOwedWhenGoniodStoppedRunsAtTheNextStart) {
  SimulatedRig rig;
  const std::string with_fit = plan_text("quick-normal.toml") + "\n[fit]\nmodels = [\"ggx\"]\n";
  const std::int64_t first = submit(rig, with_fit, "quick-normal-fit.toml");
  ASSERT_GT(first, 0);
  rig.wait_for_run_state(first, {"completed"}, 60);
  stream_until(rig, first, "fit", "done");
  rig.stop_goniod();

  // A copy of that run, completed with its samples but never fitted: what a goniod killed
  // between the completion and the fit leaves behind.
  std::int64_t owed = 0;
  {
    daemon::Store store(rig.db_file());
    const auto run = store.run(first);
    ASSERT_TRUE(run.has_value());
    daemon::NewRun copy;
    copy.plan_name = run->plan_name;
    copy.plan_toml = run->plan_toml;
    copy.rig_toml = run->rig_toml;
    copy.sample_json = run->sample_json;
    copy.software_version = run->software_version;
    copy.estimated_rig_time = run->estimated_rig_time;
    copy.points = store.planned_points(first);
    owed = store.create_run(copy);
    ASSERT_TRUE(store.transition(owed, daemon::RunTransition::start, "").applied);
    std::int64_t cursor = 0;
    for (daemon::SampleRecord s : store.samples(first)) {
      s.run_id = owed;
      store.commit_sample(s, ++cursor);
    }
    ASSERT_TRUE(store.transition(owed, daemon::RunTransition::complete, "").applied);
  }
  rig.restart_goniod();
  const auto events = stream_until(rig, owed, "fit", "done");
  ASSERT_FALSE(events.empty());
  EXPECT_EQ(events.front()["data"].value("state", ""), "queued") << events.front().dump();
  EXPECT_EQ(events.back()["data"].value("origin", ""), "plan") << events.back().dump();
  const auto fits_of = [&](std::int64_t run) {
    return rig.get("/v1/runs/" + std::to_string(run) + "/fits").second.at("fits");
  };
  ASSERT_EQ(fits_of(owed).size(), 1u);
  // The same samples, the same settings: the same alpha as the fit done on completion.
  const auto alpha_of = [](const json& fit) { return fit.at("report").at("fits").at(0).value("alpha", -1.0); };
  EXPECT_NEAR(alpha_of(fits_of(owed)[0]), alpha_of(fits_of(first)[0]), 1e-9);

  // Settled: another restart queues nothing, and no run gets a second fit.
  rig.restart_goniod();
  const std::int64_t marker = submit(rig, plan_text("quick-normal.toml"), "quick-normal.toml");
  rig.wait_for_run_state(marker, {"completed"}, 60);
  auto [st, history] = rig.get("/v1/runs/" + std::to_string(owed) + "/events");
  int queued = 0;
  for (const auto& e : history.at("events"))
    queued += e.value("kind", "") == "fit" && e["data"].value("state", "") == "queued";
  EXPECT_EQ(queued, 1) << history.dump();
  EXPECT_EQ(fits_of(first).size(), 1u);
  EXPECT_EQ(fits_of(owed).size(), 1u);
}

// POST /v1/runs/{id}/fits runs on the fitter too; its answer is still the stored fit (201), and
// a fit that cannot run (no samples) or bad settings answer 400 with the reason.
TEST(FitOnCompletion, RequestedFitsRunOnTheFitterAndAnswerTheStoredFit) {
  SimulatedRig rig;
  const std::int64_t run = submit(rig, plan_text("quick-normal.toml"), "quick-normal.toml");
  ASSERT_GT(run, 0);
  rig.wait_for_run_state(run, {"completed"}, 60);
  const std::string fits = "/v1/runs/" + std::to_string(run) + "/fits";
  auto [bad_st, bad] = rig.post(fits, {{"models", {"gxx"}}});
  EXPECT_EQ(bad_st, 400) << bad.dump();
  auto [st, fit] = rig.post(fits, {{"models", {"ggx"}}, {"aperture", "point"}});
  ASSERT_EQ(st, 201) << fit.dump();
  EXPECT_EQ(fit.at("settings").at("models"), json({"ggx"}));
  auto [list_st, list] = rig.get(fits);
  ASSERT_EQ(list.at("fits").size(), 1u);
  EXPECT_EQ(list["fits"][0].value("id", 0), fit.value("id", -1));
  const auto events = stream_until(rig, run, "fit", "done");
  EXPECT_EQ(events.back()["data"].value("origin", ""), "api") << events.back().dump();
}

}  // namespace
}  // namespace gonio::test
