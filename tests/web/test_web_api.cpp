// The API the web page added (issue 14; docs/api.md), on goniod + gonio-sim as real processes:
// the page's files with their types, caching and security headers; a run's exports, which must
// be the very files gonioctl export writes; its plot (the operator's figure, with the stored fit);
// a fit's predicted curve, checked against an independent evaluation of the same model
// (daemon/files plot.hpp model_bsdf) and against the measured lobe; the refusals; the status's
// last_event_id; and the rig setting [api] estop_needs_token.
#include <gtest/gtest.h>
#include <httplib.h>

#include <cmath>
#include <cstdlib>
#include <filesystem>
#include <map>
#include <regex>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/daemon/plot.hpp"
#include "rig_harness.hpp"
#include "run_command.hpp"

namespace gonio::test {
namespace {

namespace fs = std::filesystem;
namespace gd = gonio::daemon;
using nlohmann::json;

// Two incidences of the transmitted lobe, ~23 points: a second or two at time scale 400.
const char* kPlan = R"(
[plan]
name = "web-api"
[sweep]
incidences = [0.0, 30.0]
sides = ["transmission"]
[[sweep.outgoing]]
side = "transmission"
from = -10.0
to = 30.0
step = 5.0
[sweep.refine]
near_refraction = { half_width = 4.0, step = 2.0 }
[acquisition]
integration = 0.05
repeats = 1
reference_every = 0
dark_every = 0
drift_limit = 0.05
retries = 3
)";

struct Reply {
  int status = 0;
  std::string body;
  httplib::Headers headers;
  std::string header(const std::string& name) const {
    const auto it = headers.find(name);
    return it == headers.end() ? std::string() : it->second;
  }
  json parsed() const { return json::parse(body, nullptr, false); }
};

Reply request(const SimulatedRig& rig, const std::string& method, const std::string& path,
              httplib::Headers headers = {}) {
  httplib::Client client(rig.url());
  client.set_connection_timeout(5);
  client.set_read_timeout(30);
  httplib::Result r = method == "GET"    ? client.Get(path.c_str(), headers)
                      : method == "HEAD" ? client.Head(path.c_str(), headers)
                                         : client.Post(path.c_str(), headers, "", "application/json");
  if (!r) return {};
  return {r->status, r->body, r->headers};
}

class WebApi : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    RigOptions options;
    options.time_scale = 400;
    rig_ = new SimulatedRig(options);
    auto [status, body] = rig_->post("/v1/runs", {{"plan_toml", kPlan}, {"plan_name", "web-api.toml"}});
    ASSERT_EQ(status, 201) << body.dump();
    run_ = body.at("id").get<std::int64_t>();
    rig_->wait_for_run_state(run_, {"completed"}, 60);
    // An aperture-averaged fit (the default) and a point-model one, fixed eta and scale.
    auto [s1, averaged] = rig_->post("/v1/runs/" + run() + "/fits", {{"models", {"ggx", "beckmann"}}});
    ASSERT_EQ(s1, 201) << averaged.dump();
    averaged_fit_ = averaged.at("id").get<std::int64_t>();
    auto [s2, point] = rig_->post("/v1/runs/" + run() + "/fits", {{"models", {"ggx"}}, {"aperture", "point"}});
    ASSERT_EQ(s2, 201) << point.dump();
    point_fit_ = point.at("id").get<std::int64_t>();
    point_alpha_ = point.at("report").at("fits").at(0).at("alpha").get<double>();
  }
  static void TearDownTestSuite() {
    delete rig_;
    rig_ = nullptr;
  }
  static std::string run() { return std::to_string(run_); }
  static Reply get(const std::string& path, httplib::Headers headers = {}) { return request(*rig_, "GET", path, headers); }
  // gonioctl export, as an operator runs it: its output file's text.
  static std::string gonioctl_export(std::vector<std::string> args, const fs::path& out) {
    std::vector<std::string> argv{GONIOCTL_BIN, "export", run()};
    argv.insert(argv.end(), args.begin(), args.end());
    argv.insert(argv.end(), {"--out", out.string(), "--url", rig_->url(), "--token-file", rig_->token_file()});
    const CommandResult r = run_command(argv);
    EXPECT_EQ(r.exit_code, 0) << r.err;
    return fs::is_regular_file(out) ? read_text_file(out.string()) : std::string();
  }

  static SimulatedRig* rig_;
  static std::int64_t run_, averaged_fit_, point_fit_;
  static double point_alpha_;
};
SimulatedRig* WebApi::rig_ = nullptr;
std::int64_t WebApi::run_ = 0, WebApi::averaged_fit_ = 0, WebApi::point_fit_ = 0;
double WebApi::point_alpha_ = 0;

TEST_F(WebApi, ThePageIsServedWithItsTypesAndAStrictPolicy) {
  const std::map<std::string, std::string> files = {
      {"/", "text/html; charset=utf-8"},
      {"/web/app.js", "text/javascript; charset=utf-8"},
      {"/web/plot.js", "text/javascript; charset=utf-8"},
      {"/web/style.css", "text/css; charset=utf-8"},
      {"/web/favicon.svg", "image/svg+xml"},
      {"/web/vendor/dygraph.min.js", "text/javascript; charset=utf-8"},
      {"/web/vendor/dygraph.min.css", "text/css; charset=utf-8"}};
  for (const auto& [path, type] : files) {
    SCOPED_TRACE(path);
    const Reply r = get(path);
    ASSERT_EQ(r.status, 200);
    EXPECT_EQ(r.header("Content-Type"), type);
    EXPECT_EQ(r.header("Cache-Control"), "no-cache");
    EXPECT_FALSE(r.body.empty());
    const std::string etag = r.header("ETag");
    ASSERT_TRUE(std::regex_match(etag, std::regex("\"[0-9a-f]{20}\""))) << etag;
    // Unchanged: 304 without a body; another tag: the file again.
    const Reply again = get(path, {{"If-None-Match", etag}});
    EXPECT_EQ(again.status, 304);
    EXPECT_TRUE(again.body.empty());
    EXPECT_EQ(get(path, {{"If-None-Match", "\"0\""}}).status, 200);
    EXPECT_EQ(request(*rig_, "HEAD", path).status, 200);
  }
  // The dygraphs goniod serves is Debian's file, byte for byte.
  EXPECT_EQ(get("/web/vendor/dygraph.min.js").body, read_text_file("/usr/share/javascript/dygraphs/dygraph.min.js"));
  EXPECT_NE(get("/").body.find("<script src=\"/web/app.js\" type=\"module\">"), std::string::npos);

  // Every answer, the page's and the API's, carries the policy; the API's are never cached.
  for (const std::string path : {"/", "/v1/status", "/v1/runs", "/web/nothing", "/v1/nothing"}) {
    SCOPED_TRACE(path);
    const Reply r = get(path);
    const std::string csp = r.header("Content-Security-Policy");
    EXPECT_NE(csp.find("default-src 'self'"), std::string::npos) << csp;
    EXPECT_NE(csp.find("script-src 'self'"), std::string::npos) << csp;
    EXPECT_NE(csp.find("style-src 'self'"), std::string::npos) << csp;
    EXPECT_NE(csp.find("frame-ancestors 'none'"), std::string::npos) << csp;
    EXPECT_EQ(csp.find("unsafe"), std::string::npos) << csp;
    EXPECT_EQ(r.header("X-Content-Type-Options"), "nosniff");
    EXPECT_EQ(r.header("X-Frame-Options"), "DENY");
    if (path.rfind("/v1/", 0) == 0) {
      EXPECT_EQ(r.header("Cache-Control"), "no-store");
    }
  }
  const Reply missing = get("/web/nothing.js");
  EXPECT_EQ(missing.status, 404);
  EXPECT_NE(missing.body.find("no such file: /web/nothing.js (the page is at /)"), std::string::npos) << missing.body;
  EXPECT_EQ(get("/web/../v1/status").status, 400);  // the pre-routing path checks hold for the page too
  EXPECT_EQ(get("/?x=1").status, 400);
  const Reply post = request(*rig_, "POST", "/");
  EXPECT_EQ(post.status, 401);  // a write without the token, as anywhere
  auto [status, body] = rig_->post_raw("/", "");
  EXPECT_EQ(status, 405) << body.dump();
}

TEST_F(WebApi, ExportsAreTheFilesGonioctlWrites) {
  const fs::path dir = fs::path(rig_->dir()) / "exports";
  fs::create_directories(dir);
  const Reply csv = get("/v1/runs/" + run() + "/export?format=csv");
  ASSERT_EQ(csv.status, 200) << csv.body;
  EXPECT_EQ(csv.header("Content-Type"), "text/csv; charset=utf-8");
  EXPECT_EQ(csv.header("Content-Disposition"), "attachment; filename=\"run" + run() + ".csv\"");
  EXPECT_EQ(csv.body, gonioctl_export({"--format", "csv"}, dir / "run.csv"));
  EXPECT_EQ(get("/v1/runs/" + run() + "/export").body, csv.body);  // csv is the default

  const Reply zemax = get("/v1/runs/" + run() + "/export?format=zemax&side=transmission");
  ASSERT_EQ(zemax.status, 200) << zemax.body;
  EXPECT_EQ(zemax.header("Content-Disposition"), "attachment; filename=\"run" + run() + "_transmission.bsdf\"");
  EXPECT_EQ(zemax.body, gonioctl_export({"--format", "zemax", "--side", "transmission"}, dir / "run.bsdf"));

  // pab-opto: one file per side and incidence, the same names gonioctl gives them.
  const fs::path pab = dir / "pab";
  const CommandResult r = run_command({GONIOCTL_BIN, "export", run(), "--format", "pabopto", "--out", pab.string(),
                                       "--url", rig_->url(), "--token-file", rig_->token_file()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  int files = 0;
  for (const auto& [theta, name] : std::vector<std::pair<std::string, std::string>>{{"0", "transmission_0"},
                                                                                   {"30", "transmission_30"},
                                                                                   {"29.999999999999996", "transmission_30"}}) {
    SCOPED_TRACE(theta);
    const Reply one = get("/v1/runs/" + run() + "/export?format=pabopto&side=transmission&incidence=" + theta);
    ASSERT_EQ(one.status, 200) << one.body;
    const std::string file = "run" + run() + "_" + name + ".txt";
    EXPECT_EQ(one.header("Content-Disposition"), "attachment; filename=\"" + file + "\"");
    EXPECT_EQ(one.body, read_text_file((pab / file).string()));
    ++files;
  }
  EXPECT_EQ(files, 3);
}

TEST_F(WebApi, ExportAndPlotRefusalsSayWhatToAskInstead) {
  struct Case {
    std::string path;
    int status;
    std::string message;
  };
  const std::string r = "/v1/runs/" + run();
  const std::vector<Case> cases = {
      {r + "/export?format=xls", 400, "'format' must be csv, zemax or pabopto, not 'xls'"},
      {r + "/export?format=csv&side=reflection", 400, "format=csv holds every side and incidence"},
      {r + "/export?format=zemax&incidence=0", 400, "it takes 'side', not 'incidence'"},
      {r + "/export?format=zemax&side=up", 400, "'side' must be transmission or reflection, not 'up'"},
      {r + "/export?format=zemax&side=reflection", 409, "ask for the other side"},
      {r + "/export?format=pabopto", 400, "give side= and incidence= (run " + run() + " has: transmission 0, transmission 30)"},
      {r + "/export?format=pabopto&incidence=45", 400, "no unmasked sample of that side and incidence"},
      {r + "/export?format=pabopto&incidence=x", 400, "'incidence' must be theta_i in degrees, -90 to 90"},
      {r + "/export?colour=red", 400, "unknown query parameter 'colour'"},
      {"/v1/runs/99/export", 404, "no run 99"},
      {"/v1/runs/x/export", 400, "run id 'x' is not a positive whole number"},
      {r + "/plot?format=jpeg", 400, "'format' must be svg or png, not 'jpeg'"},
      {r + "/plot?side=reflection", 409, "no positive unmasked reflection sample to plot"},
      {r + "/plot?fit=best", 400, "'fit' must be latest, none or a fit id, not 'best'"},
      {r + "/plot?fit=99", 404, "run " + run() + " has no fit 99"},
      {r + "/fits/99/curve", 404, "run " + run() + " has no fit 99"},
      {r + "/fits/x/curve", 400, "fit id 'x' is not a positive whole number"},
      {r + "/fits/" + std::to_string(point_fit_) + "/curve?model=phong", 400, "did not fit phong"},
      {r + "/fits/" + std::to_string(point_fit_) + "/curve?model=lambert", 400, "'model' must be ggx, beckmann or phong"},
      {r + "/fits/" + std::to_string(point_fit_) + "/curve?step=0", 400, "'step' must be from 0.05 to 10"},
      {r + "/fits/" + std::to_string(point_fit_) + "/curve?step=x", 400, "'step' must be a number of degrees"},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.path);
    const Reply reply = get(c.path);
    EXPECT_EQ(reply.status, c.status) << reply.body;
    const json body = reply.parsed();
    ASSERT_TRUE(body.is_object() && body.contains("error")) << reply.body;
    EXPECT_NE(body["error"].value("message", "").find(c.message), std::string::npos) << reply.body;
  }
  // A queued run has nothing to export yet: a paused run holds the queue, so the run submitted
  // after it stays queued.
  auto [s1, held] = rig_->post("/v1/runs", {{"plan_toml", kPlan}, {"plan_name", "held.toml"}});
  ASSERT_EQ(s1, 201) << held.dump();
  const std::string held_id = std::to_string(held.at("id").get<std::int64_t>());
  EXPECT_EQ(rig_->post("/v1/runs/" + held_id + "/pause", json::object()).first, 202);
  auto [s2, queued] = rig_->post("/v1/runs", {{"plan_toml", kPlan}, {"plan_name", "queued.toml"}});
  ASSERT_EQ(s2, 201) << queued.dump();
  const std::string id = std::to_string(queued.at("id").get<std::int64_t>());
  ASSERT_EQ(rig_->get("/v1/runs/" + id).second.value("state", ""), "queued");
  for (const std::string path : {"/export?format=csv", "/plot"}) {
    const Reply none = get("/v1/runs/" + id + path);
    EXPECT_EQ(none.status, 409) << none.body;
    EXPECT_NE(none.body.find("run " + id + " has no samples yet: wait for its first point"), std::string::npos) << none.body;
  }
  EXPECT_EQ(rig_->post("/v1/runs/" + id + "/abort", json::object()).first, 202);
  EXPECT_EQ(rig_->post("/v1/runs/" + held_id + "/abort", json::object()).first, 202);
}

TEST_F(WebApi, PlotIsTheOperatorsFigureWithTheLatestFit) {
  const Reply svg = get("/v1/runs/" + run() + "/plot?format=svg");
  ASSERT_EQ(svg.status, 200) << svg.body;
  EXPECT_EQ(svg.header("Content-Type"), "image/svg+xml");
  EXPECT_EQ(svg.header("Content-Disposition"), "inline; filename=\"run" + run() + "_transmission.svg\"");
  for (const std::string id : {"measured-0", "measured-30", "errors-0", "fit-0", "fit-30", "critical-pos"})
    EXPECT_NE(svg.body.find("id=\"" + id + "\""), std::string::npos) << id;
  // The latest fit is the point-model GGX one: the plot draws what plot_svg draws for it.
  EXPECT_EQ(get("/v1/runs/" + run() + "/plot").body, svg.body);
  EXPECT_EQ(get("/v1/runs/" + run() + "/plot?fit=" + std::to_string(point_fit_)).body, svg.body);
  EXPECT_NE(get("/v1/runs/" + run() + "/plot?fit=" + std::to_string(averaged_fit_)).body, svg.body);
  const Reply bare = get("/v1/runs/" + run() + "/plot?fit=none");
  EXPECT_EQ(bare.body.find("id=\"fit-0\""), std::string::npos);
  EXPECT_NE(bare.body.find("id=\"measured-0\""), std::string::npos);
  const Reply png = get("/v1/runs/" + run() + "/plot?format=png");
  ASSERT_EQ(png.status, 200) << png.body.substr(0, 200);
  EXPECT_EQ(png.header("Content-Type"), "image/png");
  EXPECT_EQ(png.body.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
}

TEST_F(WebApi, FitCurveIsTheStoredModelAlongTheRunsAngles) {
  // The point-model fit: every value is the model's f at that geometry, which plot.hpp's
  // model_bsdf computes by its own path (the plot's geometry and the stored convention).
  const Reply r = get("/v1/runs/" + run() + "/fits/" + std::to_string(point_fit_) + "/curve?step=1");
  ASSERT_EQ(r.status, 200) << r.body;
  const json curve = r.parsed();
  EXPECT_EQ(curve.value("model", ""), "ggx");
  EXPECT_EQ(curve.value("aperture", ""), "point");
  EXPECT_DOUBLE_EQ(curve.value("alpha", 0.0), point_alpha_);
  ASSERT_EQ(curve.at("curves").size(), 2u) << r.body;
  const auto samples = [&] {
    std::map<std::pair<double, double>, double> out;  // (theta_i to 1e-6 deg, theta_o) -> bsdf
    const json page = rig_->get("/v1/runs/" + run() + "/samples").second;  // kept: the loop reads into it
    for (const auto& s : page.at("samples"))
      out[{std::round(s.at("theta_i").get<double>() * 1e6) / 1e6, s.at("theta_o").get<double>()}] = s.at("bsdf").get<double>();
    return out;
  }();
  gd::PlotOptions options;  // the rig's: lit from air, transmission, the incident convention
  const gd::FitCurve fit{"ggx", point_alpha_, 1.51};
  std::size_t compared = 0, measured = 0;
  for (const auto& c : curve.at("curves")) {
    const double theta_i = c.at("theta_i").get<double>();
    EXPECT_EQ(c.value("side", ""), "transmission");
    EXPECT_EQ(c.value("lit_from", ""), "air");
    double previous = -1e9;
    for (const auto& p : c.at("points")) {
      const double theta_o = p.at(0).get<double>();
      EXPECT_GT(theta_o, previous);  // in order, once each
      previous = theta_o;
      const double want = gd::model_bsdf(fit, options, theta_i, theta_o);
      ASSERT_TRUE(p.at(1).is_number()) << p.dump();
      EXPECT_NEAR(p.at(1).get<double>(), want, 1e-9 * std::max(1.0, want)) << theta_i << " " << theta_o;
      ++compared;
      for (const auto& [key, bsdf] : samples)
        if (std::abs(key.first - theta_i) < 1e-6 && key.second == theta_o) ++measured;
    }
  }
  ASSERT_EQ(samples.size(), 23u);
  EXPECT_EQ(measured, samples.size()) << "every measured theta_o is among the curve's angles";
  EXPECT_GT(compared, 50u);

  // The aperture-averaged fit: on gonio-sim's GGX surface its curve runs through the measured
  // lobe (within 3 % where the lobe is well above the noise).
  const json averaged = get("/v1/runs/" + run() + "/fits/" + std::to_string(averaged_fit_) + "/curve").parsed();
  EXPECT_EQ(averaged.value("aperture", ""), "averaged");
  EXPECT_EQ(averaged.value("model", ""), "ggx");  // the best of ggx and beckmann
  EXPECT_EQ(get("/v1/runs/" + run() + "/fits/" + std::to_string(averaged_fit_) + "/curve?model=beckmann").parsed().value("model", ""),
            "beckmann");
  std::size_t close = 0, checked = 0;
  for (const auto& c : averaged.at("curves"))
    for (const auto& p : c.at("points")) {
      const auto it = samples.find({c.at("theta_i").get<double>(), p.at(0).get<double>()});
      if (it == samples.end() || it->second < 0.05) continue;
      ++checked;
      close += std::abs(p.at(1).get<double>() / it->second - 1) < 0.03;
    }
  EXPECT_GE(checked, 20u);
  EXPECT_EQ(close, checked);
}

TEST_F(WebApi, StatusNamesTheLastEventToFollowFrom) {
  auto [status, body] = rig_->get("/v1/status");
  ASSERT_EQ(status, 200);
  const auto last = body.at("last_event_id").get<std::int64_t>();
  std::int64_t newest = 0;
  for (std::int64_t id = 1; id <= 3; ++id) {
    auto [s, events] = rig_->get("/v1/runs/" + std::to_string(id) + "/events?limit=10000");
    if (s != 200) continue;
    for (const auto& e : events.at("events")) newest = std::max(newest, e.at("id").get<std::int64_t>());
  }
  EXPECT_EQ(last, newest);
}

// [api] estop_needs_token = false: a stop anyone who reaches goniod may press; every other
// write still needs the token. The default (true) is checked by test_api_auth.
TEST(WebApiEstop, TheRigMayLetTheStopGoWithoutTheToken) {
  const char* tmp = std::getenv("TMPDIR");
  std::string pattern = std::string(tmp && *tmp ? tmp : "/tmp") + "/gonio-web-rig-XXXXXX";
  ASSERT_NE(::mkdtemp(pattern.data()), nullptr);
  std::string text = read_text_file(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  text = std::regex_replace(text, std::regex("token_file = \"goniod.token\""),
                            "token_file = \"goniod.token\"\nestop_needs_token = false");
  ASSERT_NE(text.find("estop_needs_token = false"), std::string::npos);
  write_text_file(pattern + "/rig.toml", text);
  RigOptions options;
  options.base_rig = pattern + "/rig.toml";
  SimulatedRig rig(options);
  fs::remove_all(pattern);
  EXPECT_FALSE(rig.get("/v1/rig").second.at("api").at("estop_needs_token").get<bool>());
  const Reply stop = request(rig, "POST", "/v1/estop");
  EXPECT_EQ(stop.status, 200) << stop.body;
  EXPECT_TRUE(stop.parsed().value("confirmed", false)) << stop.body;
  std::set<std::string> stopped;
  for (const auto& row : read_command_log(rig.command_log()))
    if (row.kind == "estop") stopped.insert(row.axis);
  EXPECT_EQ(stopped, (std::set<std::string>{"sample", "detector"}));
  EXPECT_TRUE(rig.get("/v1/status").second.value("estopped", false));
  // Everything else still needs the token.
  auto [status, body] = rig.post("/v1/runs", {{"plan_toml", kPlan}}, /*with_token=*/false);
  EXPECT_EQ(status, 401) << body.dump();
  EXPECT_EQ(rig.post("/v1/runs/1/resume", json::object(), false).first, 401);
}

}  // namespace
}  // namespace gonio::test
