#include "run.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>

#include "events.hpp"
#include "gonio/analysis/geometry.hpp"
#include "sample_assembly.hpp"

namespace gonio::goniod {
namespace {

namespace ga = gonio::analysis;
namespace gd = gonio::drivers;
using nlohmann::json;

ga::AxisAngles axes_from_json(const std::string& text) {
  const json j = json::parse(text);
  ga::AxisAngles a;
  a.sample = ga::deg_to_rad(j.value("sample", 0.0));
  a.detector = ga::deg_to_rad(j.value("detector", 0.0));
  a.detector_elevation = ga::deg_to_rad(j.value("detector_elevation", 0.0));
  a.sample_azimuth = ga::deg_to_rad(j.value("sample_azimuth", 0.0));
  return a;
}

}  // namespace

RunExecution::RunExecution(const protocol::Rig& rig, Hardware& hardware, daemon::Store& store, EventLog& events,
                           RunControl& control, PointAcquisition& acquisition, References& references,
                           std::function<void(const RunProgress&)> progress)
    : rig_(rig),
      hardware_(hardware),
      store_(store),
      events_(events),
      control_(control),
      acquisition_(acquisition),
      references_(references),
      progress_(std::move(progress)) {}

RunEnd RunExecution::execute(const daemon::RunRecord& run, const daemon::Plan& plan, bool resumed) {
  const std::int64_t run_id = run.id;
  const auto points = store_.planned_points(run_id);
  const auto total = static_cast<std::int64_t>(points.size());
  const double started_at = control_.rig_now();
  references_.reset();
  acquisition_.forget_motion();  // what the last run saw of the axes is not trusted

  RunEnd end;
  // A device error ends the run suspended; the devices it names are connected and homed again
  // before the next move.
  auto suspended = [&](const gd::DeviceError& error, const std::string& reason) {
    acquisition_.distrust(error);
    end.kind = RunEnd::Kind::suspend;
    end.device = true;
    end.reason = reason;
    end.rig_time = control_.rig_now() - started_at;
    return end;
  };

  RunProgress progress;
  progress.points_total = total;
  progress.points_done = run.cursor;
  progress.estimated_left = run.estimated_rig_time;
  if (progress_) progress_(progress);

  try {
    if (auto st = acquisition_.prepare(run_id); !st) {
      control_.check();  // homing refused or cancelled by an emergency stop: a pause
      return suspended(st.error(), st.error().describe());
    }
    // The plan's integration time, auto-range on every instrument (the driver waits out each
    // range change's settle time).
    for (gd::Detector* d : {&hardware_.detector(), hardware_.monitor()}) {
      if (!d) continue;
      const gd::Result<double> applied = d->set_integration(plan.integration);
      gd::Status st = applied ? gd::ok_status() : gd::Status(applied.error());
      if (st) st = d->set_auto_range(true);
      if (!st) return suspended(st.error(), "detector: " + st.error().describe());
      // A meter with integration steps or limits (NPLC, averaging counts) says what it applies.
      if (std::abs(*applied - plan.integration) > 1e-3 * plan.integration)
        events_.append(run_id, "device",
                       std::string(d == &hardware_.detector() ? "detector" : "monitor") + " integrates " +
                           std::to_string(*applied) + " s; the plan asks " + std::to_string(plan.integration) + " s",
                       json{{"integration", *applied}, {"plan_integration", plan.integration}}.dump());
    }
    if (auto st = references_.measure(run_id, plan); !st) return suspended(st.error(), st.error().describe());

    bool retaken = resumed;
    const double settle = settle_time(rig_);
    // The point whose move was started while the previous point was being stored, and the link
    // trouble count when it started.
    std::int64_t moving_to = -1;
    std::uint64_t moving_trouble = 0;
    std::int64_t failed_early = -1;  // the point whose early start failed: a retry of that point
    for (std::int64_t idx = run.cursor; idx < total; ++idx) {
      control_.check();
      const daemon::PlannedPoint& p = points[static_cast<size_t>(idx)];
      if (p.masked) {
        daemon::SampleRecord s;
        s.run_id = run_id;
        s.point_index = idx;
        s.rig_time = control_.rig_now();
        s.readback_json = "{}";
        s.dark_id = references_.current().dark_id;
        s.reference_id = references_.current().reference_id;
        s.flags = daemon::kFlagMasked;
        store_.commit_sample(s, idx + 1);
        continue;
      }
      if (references_.due(plan)) {
        if (auto st = references_.measure(run_id, plan); !st) return suspended(st.error(), st.error().describe());
      }
      const ga::AxisAngles target = axes_from_json(p.axes_json);
      PointMeasurement m;
      bool started = moving_to == idx;
      const std::uint64_t trouble_before = started ? moving_trouble : acquisition_.link_trouble();
      int retries = failed_early == idx ? 1 : 0;
      moving_to = -1;
      failed_early = -1;
      while (true) {
        gd::Status st = started ? gd::ok_status() : acquisition_.start_move(target);
        started = false;
        if (st) st = acquisition_.wait_in_position(target, m.position_error, m.readback_json);
        if (st) {
          control_.sleep(settle);
          auto r = acquisition_.read(hardware_.detector(), plan.repeats, false, rig_.detector, m.range);
          if (r) {
            m.reading = *r;
            break;
          }
          st = r.error();
        }
        // Axes refuse motion after an emergency stop: that is a pause (Interrupted), not a fault.
        control_.check();
        acquisition_.distrust(st.error());
        if (!st.error().retryable || retries >= plan.retries)
          return suspended(st.error(), "point " + std::to_string(idx) + ": " + st.error().describe() + " after " +
                                           std::to_string(retries) + " retries; fix the cause, then resume");
        ++retries;
        events_.append(run_id, "fault", "point " + std::to_string(idx) + ": " + st.error().describe() + "; retrying",
                       json{{"point", idx}, {"retry", retries}}.dump());
        if (!acquisition_.trusted()) {
          if (auto h = acquisition_.prepare(run_id); !h) {
            control_.check();
            return suspended(h.error(), h.error().describe());
          }
        }
      }
      // Faults the Modbus link absorbed by its own retries or a reconnect during this point.
      const std::uint64_t link_retries = acquisition_.link_trouble() - trouble_before;

      // Start the next measured point's move now: this point's reduction, commit (a disk sync)
      // and events then run while the axes travel. Not when a reference is due first (it is
      // measured before that move) or a command is waiting.
      std::int64_t next = idx + 1;
      while (next < total && points[static_cast<size_t>(next)].masked) ++next;
      if (next < total && !references_.due_after_next(plan) && control_.pending() == RunControl::Stop::none) {
        moving_trouble = acquisition_.link_trouble();
        if (acquisition_.start_move(axes_from_json(points[static_cast<size_t>(next)].axes_json))) moving_to = next;
        else failed_early = next;  // started again, as any retry, when the loop gets there
      }

      m.retries = retries + static_cast<int>(std::min<std::uint64_t>(link_retries, 1000));
      m.retaken = retaken;
      m.rig_time = control_.rig_now();
      auto assembled = assemble_sample(p, m, references_.current(), references_.noise(plan), rig_, run_id);
      if (const auto* why = std::get_if<std::string>(&assembled)) {
        end.kind = RunEnd::Kind::suspend;
        end.reason = "point " + std::to_string(idx) + ": " + *why;
        end.rig_time = control_.rig_now() - started_at;
        return end;
      }
      const daemon::SampleRecord& s = std::get<daemon::SampleRecord>(assembled);
      retaken = false;

      const double spent = control_.rig_now() - started_at;
      const std::int64_t done = idx + 1;
      const double per_point = spent / static_cast<double>(done - run.cursor);
      const double left = per_point * static_cast<double>(total - done);
      daemon::EventRecord stored =
          EventLog::make(run_id, "point", "point " + std::to_string(idx) + " stored",
                         json{{"point", idx}, {"done", done}, {"total", total}, {"bsdf", s.bsdf},
                              {"sigma", s.bsdf_sigma}, {"flags", s.flags}, {"retries", s.retries},
                              {"rig_time", spent}, {"estimated_left", left}}
                             .dump());
      // The sample, the cursor and the point's event: one transaction, one disk sync; refused
      // (RunNotRunning) when the run was paused or aborted meanwhile.
      events_.write_with(stored, [&](const daemon::EventRecord* e) { return store_.commit_sample(s, done, e); });
      references_.count_point();
      progress.points_done = done;
      progress.last_point = idx;
      progress.last_bsdf = s.bsdf;
      progress.rig_time = spent;
      progress.estimated_left = left;
      if (progress_) progress_(progress);
    }
    end.kind = RunEnd::Kind::completed;
  } catch (const RunControl::Interrupted& interrupted) {
    end.kind = RunEnd::Kind::interrupted;
    end.why = interrupted.why;
  } catch (const daemon::RunNotRunning& changed) {
    end.kind = RunEnd::Kind::state_changed;
    end.reason = changed.what();
  }
  end.rig_time = control_.rig_now() - started_at;
  return end;
}

}  // namespace gonio::goniod
