// gonioctl export: a run's samples as CSV, Zemax tabular BSDF or pab-opto Mountain text
// (docs/file-formats.md). Reads GET /v1/runs/{id}, /v1/runs/{id}/samples (every page) and /v1/rig; the file
// writers are the pure ones of gonio/daemon/export.hpp.
#include "files_commands.hpp"

#include <fcntl.h>
#include <unistd.h>

#include <cerrno>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <iostream>
#include <memory>
#include <numbers>

#include "api_client.hpp"
#include "gonio/daemon/export.hpp"
#include "gonio/daemon/plot.hpp"

namespace gonio::cli {
namespace {

namespace gd = gonio::daemon;
using nlohmann::json;

struct ExportOptions {
  std::string url, token_file, run_id, format = "csv", out, side;
};

double number_or(const json& j, const char* key, double fallback) {
  return j.contains(key) && j[key].is_number() ? j[key].get<double>() : fallback;
}
std::string text_or(const json& j, const char* key, const std::string& fallback) {
  return j.contains(key) && j[key].is_string() ? j[key].get<std::string>() : fallback;
}

gd::ExportMetadata metadata_from(const json& run, const json& rig, const std::string& run_id) {
  gd::ExportMetadata m;
  m.run_id = run_id;
  m.software_version = text_or(run, "software_version", "");
  const json sample = rig.value("sample", json::object());
  m.sample_name = text_or(sample, "name", "");
  m.lit_from = text_or(sample, "lit_from", "air");
  m.btdf_convention = text_or(sample, "btdf_convention", "incident");
  m.wavelength_nm = number_or(sample, "wavelength", 0.0);  // the API gives nm
  m.sample_index = number_or(sample, "index", 0.0);
  m.isotropic = sample.value("isotropic", true);
  const json aperture = rig.value("aperture", json::object());
  const double radius = number_or(aperture, "detector_radius", 0.0);      // mm
  const double distance = number_or(aperture, "detector_distance", 0.0);  // mm
  if (radius > 0 && distance > 0) {
    // Solid angle of a circular aperture: 2 pi (1 - cos(half-angle)), half-angle atan(r / d).
    m.detector_solid_angle_sr = 2.0 * std::numbers::pi * (1.0 - std::cos(std::atan2(radius, distance)));
  }
  return m;
}

std::vector<gd::ExportSample> samples_from(const json& body) {
  std::vector<gd::ExportSample> out;
  for (const json& s : body.value("samples", json::array())) {
    gd::ExportSample x;
    x.theta_i = number_or(s, "theta_i", 0.0);
    x.theta_o = number_or(s, "theta_o", 0.0);
    x.phi_o = number_or(s, "phi_o", 0.0);
    x.side = text_or(s, "side", "transmission");
    x.bsdf = number_or(s, "bsdf", 0.0);
    x.sigma = number_or(s, "bsdf_sigma", 0.0);
    x.cos_corrected = number_or(s, "cos_corrected", 0.0);
    x.flags = s.value("flags", 0u);
    x.masked = s.value("masked", false);
    out.push_back(x);
  }
  return out;
}

// Writes `text` to `path`, never through a symbolic link: a link planted at the name could
// otherwise send the file outside the folder the operator named (O_NOFOLLOW refuses it).
void write_file(const std::filesystem::path& path, const std::string& text) {
  const int fd = ::open(path.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_NOFOLLOW | O_CLOEXEC, 0644);
  if (fd < 0) {
    const int error = errno;
    if (error == ELOOP)
      throw ClientError(kExitRefused, "will not write " + path.string() + ": it is a symbolic link; remove it or name another file");
    throw ClientError(kExitRefused, "cannot write " + path.string() + ": " + std::strerror(error) +
                                        "; check the folder exists and is writable");
  }
  std::size_t done = 0;
  while (done < text.size()) {
    const ssize_t n = ::write(fd, text.data() + done, text.size() - done);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) {
      const int error = errno;
      ::close(fd);
      throw ClientError(kExitRefused, "cannot write " + path.string() + ": " + std::strerror(error));
    }
    done += static_cast<std::size_t>(n);
  }
  if (::close(fd) != 0) throw ClientError(kExitRefused, "cannot write " + path.string() + ": " + std::strerror(errno));
}

// RUN is a run id; it also goes into file names, so nothing but digits.
void check_run_id(const std::string& run) {
  if (run.empty() || run.find_first_not_of("0123456789") != std::string::npos)
    throw ClientError(kExitUsage, "RUN must be a run id (a number); `gonioctl runs` lists them, not '" + run + "'");
}

int run_export(const ExportOptions& o) {
  check_run_id(o.run_id);
  ApiClient client(ClientConfig::resolve({o.url, o.token_file}));
  const json run = client.get("/v1/runs/" + o.run_id).json;
  const json body = client.get_all("/v1/runs/" + o.run_id + "/samples", "samples");
  const json rig = client.get("/v1/rig").json;
  const gd::ExportMetadata metadata = metadata_from(run, rig, o.run_id);
  const std::vector<gd::ExportSample> samples = samples_from(body);
  if (samples.empty())
    throw ClientError(kExitRefused, "run " + o.run_id + " has no samples yet: wait for the sweep, then export");

  if (o.format == "pabopto") {
    if (o.out.empty()) throw ClientError(kExitUsage, "--format pabopto writes one file per incidence: give --out DIR");
    std::error_code error;
    std::filesystem::create_directories(o.out, error);
    if (error) throw ClientError(kExitRefused, "cannot create " + o.out + ": " + error.message());
    const auto files = gd::write_pabopto(metadata, samples);
    for (const auto& [key, text] : files) {
      const auto path = std::filesystem::path(o.out) / ("run" + o.run_id + "_" + key + ".txt");
      write_file(path, text);
      std::cout << path.string() << "\n";
    }
    return kExitOk;
  }

  std::string text;
  if (o.format == "csv") {
    text = gd::write_csv(metadata, samples);
  } else {
    std::string side = o.side;
    if (side.empty()) {
      // The run's transmitted lobe unless it measured reflection only.
      side = "reflection";
      for (const auto& s : samples)
        if (s.side == "transmission" && !s.masked) side = "transmission";
    }
    gd::ZemaxTable table;
    try {
      table = gd::zemax_table(samples, side, metadata);
    } catch (const std::invalid_argument& e) {
      throw ClientError(kExitRefused, std::string(e.what()) + " (choose the other --side)");
    }
    for (std::size_t i = 0; i < table.incidences.size(); ++i) {
      // More scattered than incident: the data or the out-of-plane assumption is off here.
      if (table.tis[i] > 1.0)
        std::cerr << "gonioctl export: warning: TIS " << table.tis[i] << " > 1 at incidence "
                  << table.source_incidences[i]
                  << " deg: check the reference beam and the detector solid angle of the run\n";
    }
    if (const auto it = table.comments.find("skipped_incidence_deg"); it != table.comments.end())
      std::cerr << "gonioctl export: note: incidences " << it->second
                << " deg left out of the Zemax file: past the critical angle there is no refracted direction\n";
    text = gd::write_zemax(metadata, table);
  }
  if (o.out.empty()) {
    std::cout << text;
  } else {
    write_file(o.out, text);
  }
  return kExitOk;
}

struct PlotCommandOptions {
  std::string url, token_file, run_id, fit, out, side = "transmission";
  bool residuals = false;
};

// --fit MODEL:ALPHA[:ETA], e.g. ggx:0.394:1.51; eta defaults to the rig's sample index.
gd::FitCurve parse_fit(const std::string& text, double index) {
  gd::FitCurve fit;
  fit.eta = index;
  const std::size_t first = text.find(':');
  if (first == std::string::npos) throw ClientError(kExitUsage, "--fit wants MODEL:ALPHA[:ETA], e.g. ggx:0.394:1.51");
  fit.model = text.substr(0, first);
  const std::size_t second = text.find(':', first + 1);
  try {
    fit.alpha = std::stod(text.substr(first + 1, second == std::string::npos ? std::string::npos : second - first - 1));
    if (second != std::string::npos) fit.eta = std::stod(text.substr(second + 1));
  } catch (const std::exception&) {
    throw ClientError(kExitUsage, "--fit '" + text + "': ALPHA and ETA must be numbers (e.g. ggx:0.394:1.51)");
  }
  return fit;
}

int run_plot(const PlotCommandOptions& o) {
  const bool png = o.out.ends_with(".png");
  if (!png && !o.out.ends_with(".svg"))
    throw ClientError(kExitUsage, "--out " + o.out + ": name a .svg or .png file");
  check_run_id(o.run_id);
  ApiClient client(ClientConfig::resolve({o.url, o.token_file}));
  const json body = client.get_all("/v1/runs/" + o.run_id + "/samples", "samples");
  const json rig = client.get("/v1/rig").json;
  const json sample = rig.value("sample", json::object());
  gd::PlotOptions options;
  options.title = "run " + o.run_id + (sample.contains("name") ? " - " + text_or(sample, "name", "") : "");
  options.side = o.side;
  options.lit_from = text_or(sample, "lit_from", "air");
  options.btdf_convention = text_or(sample, "btdf_convention", "incident");
  options.sample_index = number_or(sample, "index", 1.5);
  if (!o.fit.empty()) options.fit = parse_fit(o.fit, options.sample_index);
  std::string svg;
  try {
    const auto samples = samples_from(body);
    svg = o.residuals ? gd::residual_svg(samples, options) : gd::plot_svg(samples, options);
    if (png) svg = gd::svg_to_png(svg);
  } catch (const std::invalid_argument& e) {
    throw ClientError(kExitRefused, e.what());
  }
  write_file(o.out, svg);
  std::cout << o.out << "\n";
  return kExitOk;
}

}  // namespace

void add_files_commands(CLI::App& app, int& exit_code) {
  auto options = std::make_shared<ExportOptions>();
  CLI::App* cmd = app.add_subcommand("export", "write a run's measured BSDF as CSV, Zemax .bsdf or pab-opto text");
  cmd->add_option("RUN", options->run_id, "run id")->required();
  cmd->add_option("--format", options->format, "csv (default), zemax or pabopto")
      ->check(CLI::IsMember({"csv", "zemax", "pabopto"}));
  cmd->add_option("--out", options->out, "output file (csv, zemax; default stdout) or folder (pabopto)");
  cmd->add_option("--side", options->side, "zemax: transmission or reflection (default: transmission if measured)")
      ->check(CLI::IsMember({"transmission", "reflection"}));
  cmd->add_option("--url", options->url, "goniod's address (else GONIO_URL, the config file, http://127.0.0.1:8750)");
  cmd->add_option("--token-file", options->token_file, "goniod's token file (else GONIO_TOKEN_FILE)");
  auto plot_options = std::make_shared<PlotCommandOptions>();
  CLI::App* plot = app.add_subcommand("plot", "draw a run's BSDF against theta_o (SVG), one curve per incidence");
  plot->add_option("RUN", plot_options->run_id, "run id")->required();
  plot->add_option("--out", plot_options->out, "output file, .svg or .png")->required();
  plot->add_option("--fit", plot_options->fit, "model to draw as lines: MODEL:ALPHA[:ETA], e.g. ggx:0.394:1.51");
  plot->add_flag("--residuals", plot_options->residuals, "plot (measured - model) / sigma instead (needs --fit)");
  plot->add_option("--side", plot_options->side, "transmission (default) or reflection")
      ->check(CLI::IsMember({"transmission", "reflection"}));
  plot->add_option("--url", plot_options->url, "goniod's address (else GONIO_URL, the config file, http://127.0.0.1:8750)");
  plot->add_option("--token-file", plot_options->token_file, "goniod's token file (else GONIO_TOKEN_FILE)");
  plot->callback([plot_options, &exit_code] {
    try {
      exit_code = run_plot(*plot_options);
    } catch (const ClientError& e) {
      std::cerr << "gonioctl plot: " << e.what() << "\n";
      exit_code = e.exit_code();
    }
  });

  cmd->callback([options, &exit_code] {
    try {
      exit_code = run_export(*options);
    } catch (const ClientError& e) {
      std::cerr << "gonioctl export: " << e.what() << "\n";
      exit_code = e.exit_code();
    }
  });
}

}  // namespace gonio::cli
