// goniod's fitter: one worker thread and a bounded queue, so a fit (seconds of Ceres work) never
// runs on an HTTP thread or on the engine's thread. Two kinds of job: a fit the API asked for
// (POST /v1/runs/{id}/fits) and the plan's [fit] when its run completes (plan-file.md). Every
// job announces itself on the event stream: kind "fit", data.state started | done | failed.
#pragma once

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <nlohmann/json.hpp>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/store.hpp"

namespace gonio::goniod {

class EventLog;

// The fit requests (fit_settings_from_json fields) for a plan's [fit] table: models as given,
// point_model as aperture "point"; no incidence: the default (normal incidence); one incidence:
// that one; every incidence the plan measures: selection "all"; any other subset: one fit per
// incidence (the fit selects one incidence or all of them).
std::vector<nlohmann::json> fit_requests_for_plan(const daemon::FitOnCompletion& fit,
                                                  const std::vector<double>& plan_incidences);

class Fitter {
 public:
  // Every fit event goes out through `events` (the store's log and the live stream, in sequence).
  Fitter(daemon::Store& store, EventLog& events, std::string software_version, std::size_t max_queued = 8);
  ~Fitter();  // stop()
  Fitter(const Fitter&) = delete;
  Fitter& operator=(const Fitter&) = delete;

  // Starts the worker, first queueing the plan fits owed by completed runs (goniod stopped
  // before it ran them): nothing a plan asked for is lost to a restart.
  void start();
  // Finishes the fit in hand (Ceres cannot be interrupted) and drops the queued ones; start()
  // on the same database queues them again.
  void stop();

  struct Outcome {
    enum class Status { done, bad_request, not_found, failed } status = Status::failed;
    daemon::FitRecord record;  // status done
    std::string error;         // otherwise: why, and what to do
  };

  // Queues a fit of run `run_id` with `request` (fit settings JSON). Returns the job id, or
  // nullopt when max_queued jobs wait already.
  std::optional<std::int64_t> submit(std::int64_t run_id, nlohmann::json request);
  // The outcome of job `job` once it has finished, waiting up to `timeout` for it; nullopt while
  // it is queued or running (or unknown: outcomes of the last 64 jobs are kept).
  std::optional<Outcome> wait(std::int64_t job, std::chrono::milliseconds timeout);

  // For the engine's EventSink (called on the engine's thread, returns at once): a run's
  // "completed" state event queues the fits its plan's [fit] asks for.
  void on_event(const daemon::EventRecord& event);

 private:
  struct Job {
    std::int64_t id = 0;
    std::int64_t run_id = 0;
    std::optional<nlohmann::json> request;  // nullopt: the plan's [fit] of a completed run
  };
  void worker();
  void run_plan_fits(const Job& job);  // the plan's fits not yet done or failed
  std::vector<std::int64_t> runs_owing_plan_fits();
  // The plan's [fit] requests; empty without [fit], nullopt without the run. Throws when the
  // stored plan or rig no longer parses.
  std::optional<std::vector<nlohmann::json>> plan_fit_requests(std::int64_t run_id);
  std::set<std::string> settled_plan_fits(std::int64_t run_id);  // requests (dumped) that ended
  Outcome run_fit(std::int64_t run_id, const nlohmann::json& request, const std::string& origin);
  void emit(std::int64_t run_id, const std::string& message, const nlohmann::json& data);
  std::optional<std::int64_t> enqueue(std::int64_t run_id, std::optional<nlohmann::json> request);

  daemon::Store& store_;
  EventLog& events_;
  std::string software_version_;
  std::size_t max_queued_;

  std::mutex mutex_;
  std::condition_variable changed_;
  std::deque<Job> queue_;
  std::map<std::int64_t, Outcome> finished_;  // by job id, the last 64
  std::int64_t next_job_ = 1;
  bool stopping_ = false;
  std::thread thread_;
};

}  // namespace gonio::goniod
