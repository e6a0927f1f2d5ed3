// What the API makes from a stored run for a download or a drawing (docs/api.md): the exports
// (CSV, Zemax, pab-opto) and the plot with daemon/files' writers, the same ones gonioctl uses;
// and a stored fit's predicted curve, evaluated with analysis (predict: the fitted alpha, eta and
// scale, aperture-averaged when the fit was) and brought to the stored BTDF convention, so the web
// page draws the model without a copy of it in JavaScript. Everything is read from the store and
// the run's rig snapshot (the rig the run was measured on, not goniod's current one).
#pragma once

#include <cstdint>
#include <optional>
#include <stdexcept>
#include <string>

#include <nlohmann/json.hpp>

#include "gonio/daemon/store.hpp"

namespace gonio::goniod {

// A request these cannot answer: `kind` says whether the request (400) or the run's contents (409:
// nothing to export or draw yet) are the cause; the message says what to do.
class RunFileRefusal : public std::runtime_error {
 public:
  enum class Kind { bad_request, conflict, not_found };
  RunFileRefusal(Kind kind, const std::string& what) : std::runtime_error(what), kind_(kind) {}
  Kind kind() const { return kind_; }

 private:
  Kind kind_;
};

struct RunFile {
  std::string body;
  std::string content_type;
  std::string filename;  // for Content-Disposition
};

struct ExportQuery {
  std::string format = "csv";            // csv | zemax | pabopto
  std::string side;                      // zemax, pabopto: transmission | reflection ("" = the run's)
  std::optional<double> incidence;       // pabopto: theta_i of the one file, degrees
};
RunFile export_run(const daemon::Store& store, std::int64_t run_id, const ExportQuery& query);

struct PlotQuery {
  std::string format = "svg";            // svg | png
  std::string side = "transmission";
  std::string fit = "latest";            // latest (the newest fit's best model, if any) | none | a fit id
};
RunFile plot_run(const daemon::Store& store, std::int64_t run_id, const PlotQuery& query);

struct CurveQuery {
  std::string model;     // "" = the fit's best model
  double step = 0.5;     // degrees between evaluated theta_o, 0.05 to 10
};
// {"run_id","fit_id","model","alpha","eta","scale","aperture","curves":[{"theta_i","lit_from",
// "side","points":[[theta_o, bsdf], ...]}]}: per (incidence, side) of the run's measured points,
// theta_o from the smallest to the largest measured one in `step`s, every measured theta_o
// included.
nlohmann::json fit_curve(const daemon::Store& store, std::int64_t run_id, std::int64_t fit_id,
                         const CurveQuery& query);

}  // namespace gonio::goniod
