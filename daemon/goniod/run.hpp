// One run on the rig, from its references to its last committed point: the point loop that puts
// point acquisition, the references and sample assembly together and commits every sample with
// the run's cursor (and the point's event) in one transaction. It changes no run state: it says
// how the run ended and the scheduler makes the transition (scheduler.hpp).
#pragma once

#include <cstdint>
#include <functional>
#include <string>

#include "acquisition.hpp"
#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/store.hpp"
#include "references.hpp"
#include "run_control.hpp"

namespace gonio::goniod {

class EventLog;

// Progress for GET /v1/status, told after every committed point.
struct RunProgress {
  std::int64_t points_done = 0, points_total = 0, last_point = -1;
  double rig_time = 0, estimated_left = 0, last_bsdf = 0;
};

struct RunEnd {
  enum class Kind {
    completed,     // every point stored
    suspend,       // a device fault, a drift or a refused reduction: `reason` says which and what to do
    interrupted,   // a pause, abort, emergency stop or shutdown (`why`)
    state_changed, // a commit found the run no longer running (an abort or pause won the race)
  } kind = Kind::completed;
  std::string reason;
  RunControl::Stop why = RunControl::Stop::none;
  bool device = false;  // suspend: a device error (the hardware is distrusted)
  double rig_time = 0;  // spent on the run this time
};

class RunExecution {
 public:
  RunExecution(const protocol::Rig& rig, Hardware& hardware, daemon::Store& store, EventLog& events,
               RunControl& control, PointAcquisition& acquisition, References& references,
               std::function<void(const RunProgress&)> progress);

  // Runs `run` (state running in the store) from its cursor. A StoreError other than the run no
  // longer running propagates (the scheduler holds the run).
  RunEnd execute(const daemon::RunRecord& run, const daemon::Plan& plan, bool resumed);

 private:
  const protocol::Rig& rig_;
  Hardware& hardware_;
  daemon::Store& store_;
  EventLog& events_;
  RunControl& control_;
  PointAcquisition& acquisition_;
  References& references_;
  std::function<void(const RunProgress&)> progress_;
};

}  // namespace gonio::goniod
