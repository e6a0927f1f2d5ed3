#include "fitter.hpp"

#include <spdlog/spdlog.h>

#include <cmath>
#include <ctime>
#include <numbers>
#include <set>
#include <stdexcept>

#include "events.hpp"
#include "gonio/daemon/fit_input.hpp"
#include "gonio/protocol/rig.hpp"

namespace gonio::goniod {
namespace {

using nlohmann::json;

constexpr std::size_t kKeptOutcomes = 64;
// Two incidences closer than this are the same (the fit's default incidence_tolerance).
constexpr double kSameIncidenceDeg = 0.5;


// The best model of a stored fit's report, with its alpha: what the "done" event names.
json best_of(const json& report) {
  json out{{"best", report.value("best", json(nullptr))}};
  if (!out["best"].is_string()) return out;
  for (const auto& f : report.value("fits", json::array()))
    if (f.value("model", "") == out["best"].get<std::string>()) {
      out["alpha"] = f.value("alpha", 0.0);
      out["alpha_sigma"] = f.value("alpha_sigma", 0.0);
    }
  return out;
}

}  // namespace

std::vector<json> fit_requests_for_plan(const daemon::FitOnCompletion& fit,
                                        const std::vector<double>& plan_incidences) {
  json base = json::object();
  if (!fit.models.empty()) base["models"] = fit.models;
  if (fit.point_model) base["aperture"] = "point";
  if (fit.incidences_deg.empty()) return {base};
  if (fit.incidences_deg.size() == 1) {
    base["incidence"] = fit.incidences_deg.front();
    return {base};
  }
  auto listed = [&](double deg) {
    for (double d : fit.incidences_deg)
      if (std::abs(d - deg) <= kSameIncidenceDeg) return true;
    return false;
  };
  bool every = !plan_incidences.empty();
  for (double rad : plan_incidences) every = every && listed(rad * 180.0 / std::numbers::pi);
  if (every) {
    base["selection"] = "all";
    return {base};
  }
  std::vector<json> out;
  for (double d : fit.incidences_deg) {
    json one = base;
    one["incidence"] = d;
    out.push_back(one);
  }
  return out;
}

Fitter::Fitter(daemon::Store& store, EventLog& events, std::string software_version, std::size_t max_queued)
    : store_(store), events_(events), software_version_(std::move(software_version)),
      max_queued_(max_queued) {}

Fitter::~Fitter() { stop(); }

void Fitter::start() {
  std::vector<std::int64_t> owed;
  try {
    owed = runs_owing_plan_fits();
  } catch (const std::exception& e) {
    spdlog::warn("fitter: cannot look for fits owed since goniod last stopped: {}", e.what());
  }
  {
    std::lock_guard lock(mutex_);
    if (thread_.joinable()) return;
  }
  // Announced before they are queued, and outside the queue's lock: an event is published under
  // the event sequence's lock, whose observer (on_event) takes the queue's lock.
  for (std::int64_t run_id : owed)
    emit(run_id, "fit owed since goniod last stopped: queued", json{{"state", "queued"}, {"origin", "plan"}});
  std::lock_guard lock(mutex_);
  stopping_ = false;
  // A backlog from the last shutdown: queued past max_queued_, which bounds what clients add.
  for (std::int64_t run_id : owed) queue_.push_back(Job{next_job_++, run_id, std::nullopt});
  thread_ = std::thread([this] { worker(); });
}

std::vector<std::int64_t> Fitter::runs_owing_plan_fits() {
  std::vector<std::int64_t> owed;
  for (const daemon::RunSummary& run : store_.runs_in_states({daemon::RunState::completed})) {
    if (run.state != daemon::RunState::completed) continue;
    const auto requests = plan_fit_requests(run.id);
    if (!requests || requests->empty()) continue;
    const auto settled = settled_plan_fits(run.id);
    for (const json& request : *requests)
      if (!settled.count(request.dump())) {
        owed.push_back(run.id);
        break;
      }
  }
  return owed;
}

std::optional<std::vector<json>> Fitter::plan_fit_requests(std::int64_t run_id) {
  const auto run = store_.run(run_id);
  if (!run) return std::nullopt;
  const protocol::Rig rig = protocol::parse_rig(run->rig_toml, "run " + std::to_string(run_id) + " rig snapshot");
  const daemon::Plan plan = daemon::parse_plan(run->plan_toml, run->plan_name + ".toml", rig);
  if (!plan.fit.requested) return std::vector<json>{};
  return fit_requests_for_plan(plan.fit, plan.incidences);
}

std::set<std::string> Fitter::settled_plan_fits(std::int64_t run_id) {
  // A plan fit that ended (done or failed) carries its request in the event; it is not repeated.
  std::set<std::string> settled;
  for (const daemon::EventRecord& e : store_.events(run_id, 0, "fit")) {
    const json data = json::parse(e.data_json, nullptr, false);
    if (!data.is_object() || data.value("origin", "") != "plan" || !data.contains("request")) continue;
    const std::string state = data.value("state", "");
    if (state == "done" || state == "failed") settled.insert(data["request"].dump());
  }
  return settled;
}

void Fitter::stop() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
    if (!queue_.empty()) spdlog::warn("fitter: {} queued fit(s) dropped at shutdown", queue_.size());
    queue_.clear();
  }
  changed_.notify_all();
  if (thread_.joinable()) thread_.join();
}

std::optional<std::int64_t> Fitter::enqueue(std::int64_t run_id, std::optional<json> request) {
  std::int64_t id = 0;
  {
    std::lock_guard lock(mutex_);
    if (stopping_ || queue_.size() >= max_queued_) return std::nullopt;
    id = next_job_++;
    queue_.push_back(Job{id, run_id, std::move(request)});
  }
  changed_.notify_all();
  return id;
}

std::optional<std::int64_t> Fitter::submit(std::int64_t run_id, json request) {
  return enqueue(run_id, std::move(request));
}

std::optional<Fitter::Outcome> Fitter::wait(std::int64_t job, std::chrono::milliseconds timeout) {
  std::unique_lock lock(mutex_);
  changed_.wait_for(lock, timeout, [&] { return stopping_ || finished_.count(job) > 0; });
  const auto it = finished_.find(job);
  if (it == finished_.end()) return std::nullopt;
  return it->second;
}

void Fitter::on_event(const daemon::EventRecord& event) {
  if (event.kind != "state" || event.run_id <= 0) return;
  const json data = json::parse(event.data_json.empty() ? "{}" : event.data_json, nullptr, false);
  if (data.is_discarded() || !data.is_object() || data.value("state", "") != "completed") return;
  // Whether the plan asked for a fit is read on the worker (parsing is not the engine's job).
  if (!enqueue(event.run_id, std::nullopt))
    spdlog::warn("run {}: the fitter's queue is full; fit it with 'gonioctl fit {}'", event.run_id, event.run_id);
}

void Fitter::worker() {
  for (;;) {
    Job job;
    {
      std::unique_lock lock(mutex_);
      changed_.wait(lock, [&] { return stopping_ || !queue_.empty(); });
      if (stopping_) return;
      job = std::move(queue_.front());
      queue_.pop_front();
    }
    Outcome outcome;
    if (job.request) {
      outcome = run_fit(job.run_id, *job.request, "requested through the API");
    } else {
      run_plan_fits(job);
      outcome.status = Outcome::Status::done;
    }
    {
      std::lock_guard lock(mutex_);
      finished_[job.id] = std::move(outcome);
      while (finished_.size() > kKeptOutcomes) finished_.erase(finished_.begin());
    }
    changed_.notify_all();
  }
}

void Fitter::run_plan_fits(const Job& job) {
  std::optional<std::vector<json>> requests;
  try {
    requests = plan_fit_requests(job.run_id);
  } catch (const std::exception& e) {
    emit(job.run_id, std::string("fit failed: the stored plan or rig no longer parses: ") + e.what(),
         json{{"state", "failed"}, {"origin", "plan"}, {"reason", e.what()}});
    return;
  }
  if (!requests) return;
  const auto settled = settled_plan_fits(job.run_id);  // a restart after some of them ran
  for (const json& request : *requests)
    if (!settled.count(request.dump())) run_fit(job.run_id, request, "the plan's [fit]");
}

Fitter::Outcome Fitter::run_fit(std::int64_t run_id, const json& request, const std::string& origin) {
  const std::string source = origin == "the plan's [fit]" ? "plan" : "api";
  emit(run_id, "fit started (" + origin + ")", json{{"state", "started"}, {"origin", source}, {"request", request}});
  Outcome out;
  const auto started = std::chrono::steady_clock::now();
  try {
    const daemon::StoredFit fit = daemon::fit_stored_run(store_, run_id, request, software_version_);
    out.status = Outcome::Status::done;
    out.record = fit.record;
    const json result = json::parse(fit.record.result_json, nullptr, false);
    json data = best_of(result.is_object() ? result.value("report", json::object()) : json::object());
    data["state"] = "done";
    data["origin"] = source;
    data["request"] = request;
    data["fit_id"] = fit.record.id;
    data["seconds"] = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    std::string message = "fit " + std::to_string(fit.record.id) + " done";
    if (data["best"].is_string()) {
      char alpha[64];
      std::snprintf(alpha, sizeof alpha, "%.4g +- %.2g", data.value("alpha", 0.0), data.value("alpha_sigma", 0.0));
      message += ": best " + data["best"].get<std::string>() + ", alpha " + alpha;
    } else {
      message += ": no model converged (see the stored report)";
    }
    emit(run_id, message, data);
  } catch (const std::out_of_range& e) {
    out.status = Outcome::Status::not_found;
    out.error = e.what();
  } catch (const std::invalid_argument& e) {
    out.status = Outcome::Status::bad_request;
    out.error = e.what();
  } catch (const std::exception& e) {
    out.status = Outcome::Status::failed;
    out.error = std::string("the fit failed: ") + e.what() + " (goniod keeps running; see its log)";
  }
  if (out.status != Outcome::Status::done)
    emit(run_id, "fit failed: " + out.error,
         json{{"state", "failed"}, {"origin", source}, {"reason", out.error}, {"request", request}});
  return out;
}

void Fitter::emit(std::int64_t run_id, const std::string& message, const json& data) {
  events_.append(run_id, "fit", message, data.dump());
}

}  // namespace gonio::goniod
