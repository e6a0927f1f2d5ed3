// The planner's point order (plan.hpp: order_for_motion).
#include <algorithm>
#include <map>
#include <tuple>
#include <utility>
#include <vector>

#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/rig_model.hpp"

namespace gonio::daemon {

namespace ga = gonio::analysis;
namespace gp = gonio::protocol;

std::vector<SweepPoint> order_for_motion(std::vector<SweepPoint> points, const gp::Rig& rig) {
  // Order: points sharing the slow axes' pose (sample rotation, elevation, azimuth) form a group
  // swept along the detector arm in its backlash direction; groups are chained greedily from the
  // current pose, each group walked in whichever direction costs less.
  std::map<std::tuple<double, double, double>, std::vector<SweepPoint>> groups;
  for (SweepPoint& p : points)
    groups[{p.axes.sample, p.axes.detector_elevation, p.axes.sample_azimuth}].push_back(std::move(p));
  const auto* detector_axis = rig.axis(gp::AxisRole::detector_arm);
  const bool ascending = !detector_axis || detector_axis->backlash_side == gp::BacklashSide::below;
  std::vector<std::vector<SweepPoint>> pending;
  for (auto& [key, pts] : groups) {
    std::stable_sort(pts.begin(), pts.end(), [&](const SweepPoint& a, const SweepPoint& b) {
      return ascending ? a.axes.detector < b.axes.detector : a.axes.detector > b.axes.detector;
    });
    pending.push_back(std::move(pts));
  }
  auto walk_cost = [&](const ga::AxisAngles& start, const std::vector<SweepPoint>& pts, bool reverse) {
    double t = 0;
    ga::AxisAngles at = start;
    for (size_t k = 0; k < pts.size(); ++k) {
      const SweepPoint& p = pts[reverse ? pts.size() - 1 - k : k];
      if (p.masked) continue;
      t += move_time(rig, at, p.axes);
      at = p.axes;
    }
    return std::pair{t, at};
  };
  ga::AxisAngles at{};
  std::vector<SweepPoint> ordered;
  while (!pending.empty()) {
    size_t best = 0;
    bool best_reverse = false;
    double best_cost = 1e300;
    for (size_t g = 0; g < pending.size(); ++g) {
      for (bool reverse : {false, true}) {
        const double cost = walk_cost(at, pending[g], reverse).first;
        if (cost < best_cost) {
          best_cost = cost;
          best = g;
          best_reverse = reverse;
        }
      }
    }
    std::vector<SweepPoint>& pts = pending[best];
    if (best_reverse) std::reverse(pts.begin(), pts.end());
    at = walk_cost(at, pts, false).second;
    for (SweepPoint& p : pts) ordered.push_back(std::move(p));
    pending.erase(pending.begin() + static_cast<long>(best));
  }
  return ordered;
}

}  // namespace gonio::daemon
