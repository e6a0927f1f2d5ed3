// Files out, end to end, as an operator makes them: gonio-sim (GGX alpha 0.394, n 1.51, lit from
// air) + goniod (SimulatedRig), a short sweep at the paper's incidences submitted and followed
// with the built gonioctl, then `gonioctl export --format csv|zemax|pabopto` and `gonioctl plot`
// (SVG, PNG, --fit, --residuals). Every file is read back by the test readers (file_readers.hpp)
// and compared with the database itself (gonio::daemon::Store on goniod's file: planned points
// joined with their samples); the Zemax TIS is compared with the model's hemispherical integral;
// the SVG is parsed for its curves and the PNG's header checked. Then names with path tricks:
// whatever gonioctl accepts, it writes only inside the folder it was told.
#include <gtest/gtest.h>

#include <sys/stat.h>
#include <unistd.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <map>
#include <memory>
#include <set>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "file_readers.hpp"
#include "gonio/analysis/albedo.hpp"
#include "gonio/analysis/microfacet.hpp"
#include "gonio/daemon/export.hpp"
#include "gonio/daemon/store.hpp"
#include "rig_harness.hpp"
#include "run_command.hpp"

namespace gonio::test {
namespace {

namespace fs = std::filesystem;
namespace gd = gonio::daemon;
namespace ga = gonio::analysis;
using nlohmann::json;

constexpr double kDegree = 3.14159265358979323846 / 180.0;
const std::vector<double> kIncidences{0, 30, 60, 80};

// The paper's incidences and range, coarser (5 deg, refined to 2.5 deg near the refracted
// direction) and with short readings: a run of a few seconds at time scale 400.
const char* kPlan = R"(
[plan]
name = "files-e2e"
[sweep]
incidences = [0.0, 30.0, 60.0, 80.0]
sides = ["transmission"]
[[sweep.outgoing]]
side = "transmission"
from = -85.0
to = 85.0
step = 5.0
[sweep.refine]
near_refraction = { half_width = 10.0, step = 2.5 }
[acquisition]
integration = 0.05
repeats = 1
reference_every = 0
dark_every = 0
drift_limit = 0.05
retries = 3
)";

// One sample as the database has it: the planned point joined with its stored sample.
struct DbSample {
  double theta_i, theta_o, phi_o;
  std::string side;
  bool masked;
  double bsdf, sigma;
  std::uint32_t flags;
};

std::string read(const fs::path& path) { return read_text_file(path.string()); }

// Every regular file and link under `root`, relative paths.
std::set<std::string> tree(const fs::path& root) {
  std::set<std::string> out;
  if (!fs::exists(root)) return out;
  for (const auto& entry : fs::recursive_directory_iterator(root))
    out.insert(fs::relative(entry.path(), root).string());
  return out;
}

std::size_t count(const std::string& text, const std::string& needle) {
  std::size_t n = 0;
  for (std::size_t at = text.find(needle); at != std::string::npos; at = text.find(needle, at + 1)) ++n;
  return n;
}

// Every tag closes in order and attributes are quoted (the SVG is XML an operator's tools open).
bool well_formed(const std::string& xml, std::string& why) {
  std::vector<std::string> stack;
  std::size_t at = 0;
  while ((at = xml.find('<', at)) != std::string::npos) {
    const std::size_t end = xml.find('>', at);
    if (end == std::string::npos) return why = "unterminated tag", false;
    const std::string tag = xml.substr(at + 1, end - at - 1);
    at = end + 1;
    if (tag.starts_with('?') || tag.starts_with('!')) continue;
    if (std::count(tag.begin(), tag.end(), '"') % 2) return why = "odd quotes in <" + tag + ">", false;
    if (tag.starts_with('/')) {
      if (stack.empty() || stack.back() != tag.substr(1)) return why = "mismatched </" + tag + ">", false;
      stack.pop_back();
    } else if (!tag.ends_with('/')) {
      stack.push_back(tag.substr(0, tag.find_first_of(" \n\t")));
    }
  }
  if (!stack.empty()) return why = "unclosed <" + stack.back() + ">", false;
  return true;
}

class FilesEndToEnd : public ::testing::Test {
 protected:
  static void SetUpTestSuite() {
    RigOptions options;  // GGX 0.394, n 1.51, lit from air
    options.time_scale = 400;
    rig_ = new SimulatedRig(options);
    out_ = new fs::path(fs::path(rig_->dir()) / "out");
    fs::create_directories(*out_);
    const std::string plan = (*out_ / "files-e2e.toml").string();
    write_text_file(plan, kPlan);
    const auto r = ctl({"run", plan, "--follow", "--json"});
    ASSERT_EQ(r.exit_code, 0) << r.out << r.err;
    const auto [status, runs] = rig_->get("/v1/runs");
    ASSERT_EQ(status, 200);
    for (const auto& run : runs.at("runs")) run_ = std::max(run_, run.at("id").get<std::int64_t>());
    ASSERT_GT(run_, 0);
    const auto state = rig_->wait_for_run_state(run_, {"completed", "failed", "aborted"}, 60);
    ASSERT_EQ(state.at("state"), "completed") << state.dump();
    // The database itself, read with the project's store (goniod keeps running; WAL readers).
    gd::Store store(rig_->db_file());
    const auto points = store.planned_points(run_);
    db_ = new std::vector<DbSample>;
    for (const gd::SampleRecord& s : store.samples(run_)) {
      const auto& p = points.at(static_cast<std::size_t>(s.point_index));
      db_->push_back({p.theta_i, p.theta_o, p.phi_o, p.side, p.masked, s.bsdf, s.bsdf_sigma, s.flags});
    }
  }
  static void TearDownTestSuite() {
    delete db_;
    delete out_;
    delete rig_;
    db_ = nullptr, out_ = nullptr, rig_ = nullptr;
  }

  // The built gonioctl, as a user runs it, pointed at the rig.
  static CommandResult ctl(std::vector<std::string> args) {
    std::vector<std::string> argv{GONIOCTL_BIN};
    argv.insert(argv.end(), args.begin(), args.end());
    argv.insert(argv.end(), {"--url", rig_->url(), "--token-file", rig_->token_file()});
    return run_command(argv);
  }
  static std::string run() { return std::to_string(run_); }

  // The database's unmasked samples at an incidence.
  static std::vector<DbSample> measured(double theta_i) {
    std::vector<DbSample> out;
    for (const auto& s : *db_)
      if (!s.masked && std::abs(s.theta_i - theta_i) < 1e-9) out.push_back(s);
    return out;
  }

  static SimulatedRig* rig_;
  static fs::path* out_;
  static std::int64_t run_;
  static std::vector<DbSample>* db_;
};
SimulatedRig* FilesEndToEnd::rig_ = nullptr;
fs::path* FilesEndToEnd::out_ = nullptr;
std::int64_t FilesEndToEnd::run_ = 0;
std::vector<DbSample>* FilesEndToEnd::db_ = nullptr;

TEST_F(FilesEndToEnd, CsvHoldsEverySampleOfTheDatabase) {
  ASSERT_NE(db_, nullptr);
  const fs::path file = *out_ / "run.csv";
  const auto r = ctl({"export", run(), "--format", "csv", "--out", file.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  const CsvFile csv = parse_csv(read(file));
  EXPECT_EQ(csv.metadata.run_id, run());
  EXPECT_EQ(csv.metadata.sample_index, 1.51);
  EXPECT_EQ(csv.metadata.lit_from, "air");
  EXPECT_GT(csv.metadata.detector_solid_angle_sr, 0.0);
  ASSERT_EQ(csv.samples.size(), db_->size());
  ASSERT_GT(db_->size(), 60u);
  // Rows in point order, every value as stored (the shortest round-trip text: exact).
  for (std::size_t k = 0; k < db_->size(); ++k) {
    const DbSample& a = (*db_)[k];
    const gd::ExportSample& b = csv.samples[k];
    EXPECT_NEAR(b.theta_i, a.theta_i, 1e-9) << "row " << k;
    EXPECT_NEAR(b.theta_o, a.theta_o, 1e-9) << "row " << k;
    EXPECT_EQ(b.side, a.side);
    EXPECT_EQ(b.masked, a.masked);
    EXPECT_EQ(b.bsdf, a.bsdf) << "row " << k;
    EXPECT_EQ(b.sigma, a.sigma) << "row " << k;
    EXPECT_EQ(b.flags, a.flags) << "row " << k;
  }
  // Without --out the same text goes to stdout.
  const auto piped = ctl({"export", run(), "--format", "csv"});
  EXPECT_EQ(piped.exit_code, 0);
  EXPECT_EQ(piped.out, read(file));
}

TEST_F(FilesEndToEnd, ZemaxCellsAreTheDatabaseValuesAndTheTisAgreesWithTheModel) {
  ASSERT_NE(db_, nullptr);
  const fs::path file = *out_ / "run.bsdf";
  const auto r = ctl({"export", run(), "--format", "zemax", "--out", file.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(r.err.find("warning"), std::string::npos) << r.err;  // no TIS above 1 any more
  const gd::ZemaxTable table = parse_zemax(read(file));
  ASSERT_EQ(table.source_incidences, kIncidences);
  EXPECT_EQ(table.scatter_type, "BTDF");
  EXPECT_EQ(table.symmetry, "PlaneSymmetrical");
  std::size_t checked = 0;
  for (std::size_t i = 0; i < table.incidences.size(); ++i) {
    const double theta0 = table.incidences[i];
    EXPECT_NEAR(theta0, std::asin(std::sin(kIncidences[i] * kDegree) / 1.51) / kDegree, 1e-8);
    for (const DbSample& s : measured(kIncidences[i])) {
      // Row 0 toward the normal (theta_o < theta0), row 180 away from it; radial |theta_o - theta0|.
      const std::size_t row = s.theta_o <= theta0 ? 0 : table.azimuths.size() - 1;
      const double radial = std::abs(s.theta_o - theta0);
      const auto k = std::min_element(table.radials.begin(), table.radials.end(), [&](double a, double b) {
                       return std::abs(a - radial) < std::abs(b - radial);
                     }) - table.radials.begin();
      ASSERT_NEAR(table.radials[static_cast<std::size_t>(k)], radial, 1e-6);
      // Readings below the dark level (noise past the lobe) are written as 0.
      EXPECT_EQ(table.values[i][row][static_cast<std::size_t>(k)], std::max(s.bsdf, 0.0)) << s.theta_i << " " << s.theta_o;
      ++checked;
    }
    EXPECT_EQ(table.tis[i], gd::zemax_tis(table, i));
    for (const auto& cells : table.values[i])
      for (const double v : cells) EXPECT_GE(v, 0.0);
  }
  std::size_t unmasked = 0;
  for (const auto& s : *db_) unmasked += !s.masked;
  EXPECT_EQ(checked, unmasked);
  // The TIS against the model the simulator plays, integrated over the whole hemisphere. Beyond
  // the table's own error (tests/daemon/test_export.cpp) the rig adds its 5 deg sampling, the
  // +-85 deg range, the aperture average and noise: tolerances 3 / 3 / 4 / 9 %.
  const ga::Microfacet<double> model{ga::Distribution::ggx, 0.394, ga::G1Form::exact};
  const std::vector<double> tolerance{0.03, 0.03, 0.04, 0.09};
  for (std::size_t i = 0; i < kIncidences.size(); ++i) {
    const ga::Vec3d wi{-std::sin(kIncidences[i] * kDegree), 0, std::cos(kIncidences[i] * kDegree)};
    const double T = ga::albedo(model, wi, 1.0, 1.51, 1e-8).T;
    EXPECT_NEAR(table.tis[i], T, tolerance[i] * T) << "theta_i " << kIncidences[i];
    std::printf("rig: theta_i %2.0f: TIS %.4f, model T %.4f, relative %+.4f\n", kIncidences[i], table.tis[i], T,
                table.tis[i] / T - 1);
    RecordProperty("tis_" + std::to_string(static_cast<int>(kIncidences[i])), std::to_string(table.tis[i]));
  }
}

TEST_F(FilesEndToEnd, PaboptoFilesOnePerIncidenceWithTheDatabaseValues) {
  ASSERT_NE(db_, nullptr);
  const fs::path folder = *out_ / "pabopto";
  const auto r = ctl({"export", run(), "--format", "pabopto", "--out", folder.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(tree(folder).size(), kIncidences.size());
  EXPECT_EQ(count(r.out, "\n"), kIncidences.size());  // one path per line
  for (const double theta_i : kIncidences) {
    const fs::path file = folder / ("run" + run() + "_transmission_" + std::to_string(static_cast<int>(theta_i)) + ".txt");
    ASSERT_TRUE(fs::exists(file)) << file;
    EXPECT_NE(r.out.find(file.string()), std::string::npos) << r.out;
    const PaboptoFile back = parse_pabopto(read(file));
    EXPECT_EQ(back.intheta, theta_i);
    EXPECT_EQ(back.inphi, 180.0);
    const auto expected = measured(theta_i);
    ASSERT_EQ(back.points.size(), expected.size());
    for (std::size_t k = 0; k < expected.size(); ++k) {
      const auto& p = back.points[k];
      EXPECT_GT(p.theta, 90.0);  // transmitted: past 90 deg from the lit side's normal
      const double theta_o = (p.phi == 180.0 ? -1.0 : 1.0) * (180.0 - p.theta);
      EXPECT_NEAR(theta_o, expected[k].theta_o, 1e-9);
      EXPECT_EQ(p.value, expected[k].bsdf);
    }
  }
}

TEST_F(FilesEndToEnd, PlotsAreValidSvgWithOneCurvePerIncidenceAndAValidPng) {
  ASSERT_NE(db_, nullptr);
  const std::string fit = "ggx:0.394:1.51";
  const fs::path svg = *out_ / "run.svg", png = *out_ / "run.png", residuals = *out_ / "residuals.svg";
  for (const auto& [file, extra] : std::vector<std::pair<fs::path, std::vector<std::string>>>{
           {svg, {"--fit", fit}}, {png, {"--fit", fit}}, {residuals, {"--fit", fit, "--residuals"}}}) {
    std::vector<std::string> args{"plot", run(), "--out", file.string()};
    args.insert(args.end(), extra.begin(), extra.end());
    const auto r = ctl(args);
    ASSERT_EQ(r.exit_code, 0) << file << ": " << r.err;
    EXPECT_EQ(r.out, file.string() + "\n");
  }
  std::string why;
  const std::string text = read(svg);
  ASSERT_TRUE(well_formed(text, why)) << why;
  EXPECT_EQ(count(text, "<path id=\"measured-"), kIncidences.size());
  EXPECT_EQ(count(text, "<path id=\"errors-"), kIncidences.size());
  EXPECT_EQ(count(text, "<path id=\"fit-"), kIncidences.size());
  for (const double theta_i : kIncidences)
    EXPECT_NE(text.find("id=\"measured-" + std::to_string(static_cast<int>(theta_i)) + "\""), std::string::npos);
  EXPECT_EQ(count(text, "<path id=\"critical-"), 2u);
  const std::string residual_text = read(residuals);
  ASSERT_TRUE(well_formed(residual_text, why)) << why;
  EXPECT_EQ(count(residual_text, "<path id=\"residual-"), kIncidences.size());
  // PNG: the signature, an IHDR chunk first, the figure's size (800 x 560), and IEND last.
  const std::string bytes = read(png);
  ASSERT_GT(bytes.size(), 33u);
  EXPECT_EQ(bytes.substr(0, 8), std::string("\x89PNG\r\n\x1a\n", 8));
  EXPECT_EQ(bytes.substr(12, 4), "IHDR");
  const auto u32 = [&](std::size_t at) {
    std::uint32_t v = 0;
    for (std::size_t k = 0; k < 4; ++k) v = (v << 8) | static_cast<unsigned char>(bytes[at + k]);
    return v;
  };
  EXPECT_EQ(u32(16), 800u);
  EXPECT_EQ(u32(20), 560u);
  EXPECT_EQ(bytes.substr(bytes.size() - 8, 4), "IEND");
  // Without --fit there is nothing to draw residuals of: a usage refusal, no file.
  const fs::path none = *out_ / "none.svg";
  const auto refused = ctl({"plot", run(), "--residuals", "--out", none.string()});
  EXPECT_NE(refused.exit_code, 0);
  EXPECT_FALSE(fs::exists(none));
}

TEST_F(FilesEndToEnd, PathTricksNeverWriteOutsideTheNamedFolder) {
  ASSERT_NE(db_, nullptr);
  const fs::path sandbox = *out_ / "sandbox", inside = sandbox / "inside", outside = sandbox / "outside";
  fs::create_directories(inside);
  fs::create_directories(outside);
  const auto nothing_outside = [&] { EXPECT_TRUE(tree(outside).empty()) << "written outside: " << *tree(outside).begin(); };

  // A run id with a path in it is refused before anything is asked or written.
  for (const std::string& bad : std::vector<std::string>{"../" + run(), run() + "/../..", "/etc/passwd", "1;2", ""}) {
    const auto r = ctl({"export", bad, "--format", "pabopto", "--out", inside.string()});
    EXPECT_EQ(r.exit_code, 2) << "'" << bad << "': " << r.err;
    const auto p = ctl({"plot", bad, "--out", (inside / "x.svg").string()});
    EXPECT_EQ(p.exit_code, 2) << "'" << bad << "'";
  }
  EXPECT_TRUE(tree(inside).empty());

  // The folder named with ../ and as an absolute path: the files land in that folder, named by
  // the run and the incidence only.
  const fs::path dotted = inside / ".." / "inside" / "via-dots";
  auto r = ctl({"export", run(), "--format", "pabopto", "--out", dotted.string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  for (const auto& name : tree(inside / "via-dots")) EXPECT_EQ(name.find('/'), std::string::npos) << name;
  EXPECT_EQ(tree(inside / "via-dots").size(), kIncidences.size());
  r = ctl({"export", run(), "--format", "pabopto", "--out", fs::absolute(inside / "absolute").string()});
  ASSERT_EQ(r.exit_code, 0) << r.err;
  EXPECT_EQ(tree(inside / "absolute").size(), kIncidences.size());

  // A symbolic link planted where a file will be written (pointing outside) is not followed.
  const fs::path planted = inside / "planted";
  fs::create_directories(planted);
  fs::create_symlink(outside / "stolen.txt", planted / ("run" + run() + "_transmission_0.txt"));
  r = ctl({"export", run(), "--format", "pabopto", "--out", planted.string()});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_NE(r.err.find("symbolic link"), std::string::npos) << r.err;
  fs::create_symlink(outside / "stolen.csv", inside / "link.csv");
  r = ctl({"export", run(), "--format", "csv", "--out", (inside / "link.csv").string()});
  EXPECT_EQ(r.exit_code, 1);
  fs::create_symlink(outside / "stolen.svg", inside / "link.svg");
  r = ctl({"plot", run(), "--out", (inside / "link.svg").string()});
  EXPECT_EQ(r.exit_code, 1);
  nothing_outside();

  // A folder where a file is expected, and a file where a folder is expected: refused cleanly.
  r = ctl({"export", run(), "--format", "csv", "--out", inside.string()});
  EXPECT_EQ(r.exit_code, 1);
  write_text_file((inside / "plain").string(), "x");
  r = ctl({"export", run(), "--format", "pabopto", "--out", (inside / "plain").string()});
  EXPECT_EQ(r.exit_code, 1);
  EXPECT_EQ(read(inside / "plain"), "x");
  // pabopto without a folder: a usage error.
  EXPECT_EQ(ctl({"export", run(), "--format", "pabopto"}).exit_code, 2);
  nothing_outside();
}

}  // namespace
}  // namespace gonio::test
