// gonioctl fit RUN: asks goniod to fit the run's stored samples (POST /v1/runs/{id}/fits) and prints
// one row per model: alpha +- sigma, the residual, the validation at every other incidence, the
// time; then the best model by AIC. goniod stores the fit with all its settings.
#include "fit_commands.hpp"

#include <cstdio>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "api_client.hpp"

namespace gonio::cli {
namespace {

using nlohmann::json;

struct FitCommandOptions {
  std::string url, token_file, run;
  std::string models;
  double incidence = 0.0;
  bool incidence_given = false;
  bool point_model = false;
  bool json_out = false;
};

std::vector<std::string> split_models(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream in(text);
  for (std::string m; std::getline(in, m, ',');)
    if (!m.empty()) out.push_back(m);
  if (out.empty()) throw ClientError(kExitUsage, "--models needs at least one of ggx, beckmann, phong (comma-separated)");
  return out;
}

std::string incidence_text(double degrees) {
  char text[48];
  std::snprintf(text, sizeof text, "incidence %g deg", degrees);
  return text;
}

void print_table(const json& fit) {
  const json& report = fit.at("report");
  const json& settings = fit.at("settings");
  std::printf("fit %lld of run %lld: %s model, %s, %zu of %zu samples fitted\n",
              static_cast<long long>(fit.at("id").get<std::int64_t>()),
              static_cast<long long>(fit.at("run_id").get<std::int64_t>()),
              settings.at("aperture").get<std::string>() == "averaged" ? "aperture-averaged" : "point-value",
              settings.at("selection").get<std::string>() == "all"
                  ? "all incidences"
                  : incidence_text(settings.at("incidence").get<double>()).c_str(),
              report.at("samples_selected").get<std::size_t>(), report.at("samples_total").get<std::size_t>());
  if (!report.at("refusal").is_null()) std::printf("refused: %s\n", report.at("refusal").get<std::string>().c_str());
  std::printf("%-9s %-22s %12s %9s %8s  %s\n", "model", "alpha +- sigma", "reduced chi2", "log RMS", "time s",
              "validation (incidence: log RMS / median rel. error)");
  for (const auto& m : report.at("fits")) {
    char alpha[64];
    std::snprintf(alpha, sizeof alpha, "%.5g +- %.2g", m.at("alpha").get<double>(), m.at("alpha_sigma").get<double>());
    std::string validation;
    for (const auto& v : m.at("validation")) {
      char row[96];
      std::snprintf(row, sizeof row, "%s%g%s: %.3g / %.3g", validation.empty() ? "" : ", ",
                    v.at("incidence").get<double>(), v.at("in_fit").get<bool>() ? "*" : "",
                    v.at("log_rms").get<double>(), v.at("median_relative_error").get<double>());
      validation += row;
    }
    std::printf("%-9s %-22s %12.4g %9.4g %8.3f  %s\n", m.at("model").get<std::string>().c_str(), alpha,
                m.at("reduced_chi2").get<double>(), m.at("log_rms").get<double>(), m.at("time_seconds").get<double>(),
                validation.c_str());
    if (!m.at("ok").get<bool>()) std::printf("          refused: %s\n", m.at("refusal").get<std::string>().c_str());
    else if (!m.value("goodness", std::string()).empty())
      std::printf("          %s\n", m.at("goodness").get<std::string>().c_str());
  }
  std::printf("(* = the incidence fitted)\n");
  if (!report.at("best").is_null())
    std::printf("best by AIC: %s (%s)\n", report.at("best").get<std::string>().c_str(),
                report.at("comparison").get<std::string>().c_str());
  else
    std::printf("no model was accepted\n");
  // Whether any model describes the data within its uncertainties, not only which is least bad.
  if (!report.value("goodness", std::string()).empty())
    std::printf("%s\n", report.at("goodness").get<std::string>().c_str());
}

}  // namespace

void add_fit_commands(CLI::App& app, int& exit_code) {
  auto o = std::make_shared<FitCommandOptions>();
  CLI::App* cmd = app.add_subcommand(
      "fit", "fit microfacet models to a stored run on goniod (default: the paper's protocol, normal "
             "incidence, aperture-averaged), print and store the result");
  cmd->add_option("RUN", o->run, "run id (gonioctl runs lists them)")->required();
  cmd->add_option("--models", o->models, "comma-separated: ggx,beckmann,phong (default all three)");
  cmd->add_option("--incidence", o->incidence, "fit this incidence only, degrees (default 0)");
  cmd->add_flag("--point-model", o->point_model, "fit the point value instead of the aperture average (shows its bias)");
  cmd->add_option("--url", o->url, "goniod's address (else GONIO_URL, the config file, http://127.0.0.1:8750)");
  cmd->add_option("--token-file", o->token_file, "goniod's token file (else GONIO_TOKEN_FILE)");
  cmd->add_flag("--json", o->json_out, "print the API's JSON instead of the table");
  cmd->callback([o, cmd, &exit_code] {
    try {
      std::size_t used = 0;
      long long id = 0;
      try {
        id = std::stoll(o->run, &used);
      } catch (...) {
        used = 0;
      }
      if (used != o->run.size() || id <= 0)
        throw ClientError(kExitUsage, "RUN must be a run id (a number); `gonioctl runs` lists them, not '" + o->run + "'");
      json body = json::object();
      if (!o->models.empty()) body["models"] = split_models(o->models);
      if (cmd->count("--incidence") > 0) body["incidence"] = o->incidence;
      if (o->point_model) body["aperture"] = "point";
      ApiClient client(ClientConfig::resolve({o->url, o->token_file}));
      const Result r = client.post("/v1/runs/" + std::to_string(id) + "/fits", body);
      if (o->json_out)
        std::cout << r.json.dump(2) << "\n";
      else
        print_table(r.json);
      exit_code = kExitOk;
    } catch (const ClientError& e) {
      std::cerr << "gonioctl: " << e.what() << "\n";
      exit_code = e.exit_code();
    } catch (const std::exception& e) {
      std::cerr << "gonioctl: unexpected answer from goniod: " << e.what() << "\n";
      exit_code = kExitRefused;
    }
  });
}

}  // namespace gonio::cli
