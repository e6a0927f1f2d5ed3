// The planner's point order (plan.hpp: order_for_motion): an open path through the measured
// points from the homed pose, short in plan.hpp's move_time (all axes together, the slowest one
// counts, backlash legs included, so the cost is asymmetric).
//  1. Three starting tours: detector-arm sweeps over groups of points sharing the slow axes'
//     pose, chained greedily (the in-plane case: one sweep per incidence); the nested loop walked
//     as a serpentine; plain nearest neighbour (the out-of-plane case, where the elevation changes
//     with every point and the groups are single points).
//  2. Each is improved by local search on move_time and the best kept: 2-opt (reverse a stretch;
//     the reversed stretch's own cost comes from prefix sums of the backward moves, so a trial is
//     O(1) despite the asymmetry) and Or-opt (move a run of 1-3 points elsewhere), each tried only
//     toward a point's nearest neighbours, until no move gains or a pass budget is spent.
// Masked points cost no motion (goniod stores them without moving) and go first.
#include <algorithm>
#include <cstddef>
#include <map>
#include <numeric>
#include <tuple>
#include <utility>
#include <vector>

#include "gonio/daemon/plan.hpp"
#include "gonio/daemon/rig_model.hpp"

namespace gonio::daemon {
namespace {

namespace ga = gonio::analysis;
namespace gp = gonio::protocol;

constexpr std::size_t kNeighbours = 10;       // candidate moves per point in the local search
constexpr std::size_t kLocalSearchMax = 4000;  // beyond this many points: the starting tour only
constexpr int kPasses = 50;                    // local-search passes at most
constexpr double kGain = 1e-9;                 // seconds: smaller gains are rounding, not progress

using Tour = std::vector<std::size_t>;  // indices into the measured points

class Costs {
 public:
  Costs(const gp::Rig& rig, const std::vector<SweepPoint>& points) : rig_(rig), points_(points) {
    const std::size_t n = points.size();
    if (n > kMatrixMax) return;
    matrix_.resize(n * n);
    for (std::size_t a = 0; a < n; ++a)
      for (std::size_t b = 0; b < n; ++b) matrix_[a * n + b] = move_time(rig_, points_[a].axes, points_[b].axes);
  }
  // From point a to point b; a == npos is the homed pose (all axes at 0).
  double operator()(std::size_t a, std::size_t b) const {
    static const ga::AxisAngles home{};
    if (a != npos && !matrix_.empty()) return matrix_[a * points_.size() + b];
    return move_time(rig_, a == npos ? home : points_[a].axes, points_[b].axes);
  }
  double tour(const Tour& t) const {
    double total = 0;
    for (std::size_t k = 0; k < t.size(); ++k) total += (*this)(k == 0 ? npos : t[k - 1], t[k]);
    return total;
  }
  static constexpr std::size_t npos = static_cast<std::size_t>(-1);

 private:
  // Every move's time, computed once (the local search asks for each many times).
  static constexpr std::size_t kMatrixMax = 2500;  // 50 MB of doubles at most
  const gp::Rig& rig_;
  const std::vector<SweepPoint>& points_;
  std::vector<double> matrix_;
};

// Detector-arm sweeps: points sharing (sample, elevation, azimuth) form a group swept along the
// arm in its backlash direction; groups are chained greedily from the current pose, each walked
// in whichever direction costs less.
Tour group_sweeps(const std::vector<SweepPoint>& points, const gp::Rig& rig, const Costs& cost) {
  std::map<std::tuple<double, double, double>, std::vector<std::size_t>> groups;
  for (std::size_t k = 0; k < points.size(); ++k) {
    const auto& a = points[k].axes;
    groups[{a.sample, a.detector_elevation, a.sample_azimuth}].push_back(k);
  }
  const auto* detector_axis = rig.axis(gp::AxisRole::detector_arm);
  const bool ascending = !detector_axis || detector_axis->backlash_side == gp::BacklashSide::below;
  std::vector<std::vector<std::size_t>> pending;
  for (auto& [key, members] : groups) {
    std::stable_sort(members.begin(), members.end(), [&](std::size_t a, std::size_t b) {
      return ascending ? points[a].axes.detector < points[b].axes.detector
                       : points[a].axes.detector > points[b].axes.detector;
    });
    pending.push_back(std::move(members));
  }
  auto walk = [&](std::size_t from, const std::vector<std::size_t>& members, bool reverse) {
    double t = 0;
    for (std::size_t k = 0; k < members.size(); ++k) {
      const std::size_t p = members[reverse ? members.size() - 1 - k : k];
      t += cost(from, p);
      from = p;
    }
    return t;
  };
  Tour tour;
  std::size_t at = Costs::npos;
  while (!pending.empty()) {
    std::size_t best = 0;
    bool best_reverse = false;
    double best_cost = 1e300;
    for (std::size_t g = 0; g < pending.size(); ++g) {
      for (bool reverse : {false, true}) {
        const double c = walk(at, pending[g], reverse);
        if (c < best_cost) {
          best_cost = c;
          best = g;
          best_reverse = reverse;
        }
      }
    }
    std::vector<std::size_t>& members = pending[best];
    if (best_reverse) std::reverse(members.begin(), members.end());
    tour.insert(tour.end(), members.begin(), members.end());
    at = members.back();
    pending.erase(pending.begin() + static_cast<std::ptrdiff_t>(best));
  }
  return tour;
}

// The nested loop (incidence, azimuth, side, theta_o) with every other row walked backwards.
Tour serpentine(const std::vector<SweepPoint>& points) {
  Tour tour(points.size());
  std::iota(tour.begin(), tour.end(), std::size_t{0});
  auto row = [&](std::size_t k) {
    const auto& p = points[k].point;
    return std::tuple{p.theta_i, p.phi_o, p.lobe};
  };
  std::stable_sort(tour.begin(), tour.end(), [&](std::size_t a, std::size_t b) {
    if (row(a) != row(b)) return row(a) < row(b);
    return points[a].point.theta_o < points[b].point.theta_o;
  });
  bool backwards = false;
  for (std::size_t start = 0; start < tour.size();) {
    std::size_t end = start;
    while (end < tour.size() && row(tour[end]) == row(tour[start])) ++end;
    if (backwards) std::reverse(tour.begin() + static_cast<std::ptrdiff_t>(start), tour.begin() + static_cast<std::ptrdiff_t>(end));
    backwards = !backwards;
    start = end;
  }
  return tour;
}

Tour nearest_neighbour(std::size_t n, const Costs& cost) {
  Tour tour;
  std::vector<bool> used(n, false);
  std::size_t at = Costs::npos;
  for (std::size_t step = 0; step < n; ++step) {
    std::size_t best = 0;
    double best_cost = 1e300;
    for (std::size_t k = 0; k < n; ++k) {
      if (used[k]) continue;
      const double c = cost(at, k);
      if (c < best_cost) {  // ties keep the earlier point: the plan's own order
        best_cost = c;
        best = k;
      }
    }
    used[best] = true;
    tour.push_back(best);
    at = best;
  }
  return tour;
}

// Each point's nearest others by move time in either direction (the local search's candidates).
std::vector<std::vector<std::size_t>> neighbour_lists(std::size_t n, const Costs& cost) {
  std::vector<std::vector<std::size_t>> out(n);
  std::vector<std::pair<double, std::size_t>> row;
  for (std::size_t a = 0; a < n; ++a) {
    row.clear();
    for (std::size_t b = 0; b < n; ++b)
      if (b != a) row.emplace_back(std::min(cost(a, b), cost(b, a)), b);
    const std::size_t keep = std::min(kNeighbours, row.size());
    std::partial_sort(row.begin(), row.begin() + static_cast<std::ptrdiff_t>(keep), row.end());
    for (std::size_t k = 0; k < keep; ++k) out[a].push_back(row[k].second);
  }
  return out;
}

// 2-opt and Or-opt on the open path (the homed pose fixed in front), first improvement.
void improve(Tour& tour, const Costs& cost, const std::vector<std::vector<std::size_t>>& near) {
  const std::size_t n = tour.size();
  if (n < 3) return;
  std::vector<std::size_t> pos(n);
  std::vector<double> forward(n), backward(n);  // prefix sums of t[k-1] -> t[k] and t[k] -> t[k-1]
  auto refresh = [&](std::size_t from) {  // the tour changed from index `from` on
    for (std::size_t k = from; k < n; ++k) pos[tour[k]] = k;
    forward[0] = backward[0] = 0;
    for (std::size_t k = std::max<std::size_t>(from, 1); k < n; ++k) {
      forward[k] = forward[k - 1] + cost(tour[k - 1], tour[k]);
      backward[k] = backward[k - 1] + cost(tour[k], tour[k - 1]);
    }
  };
  auto before = [&](std::size_t k) { return k == 0 ? Costs::npos : tour[k - 1]; };
  auto edge_out = [&](std::size_t k) { return k + 1 < n ? cost(tour[k], tour[k + 1]) : 0.0; };

  // Reversing tour[i..j] (i < j): prev -> t[j] ... t[i] -> next.
  auto two_opt_gain = [&](std::size_t i, std::size_t j) {
    const double old_cost = cost(before(i), tour[i]) + (forward[j] - forward[i]) + edge_out(j);
    const double new_cost = cost(before(i), tour[j]) + (backward[j] - backward[i]) +
                            (j + 1 < n ? cost(tour[i], tour[j + 1]) : 0.0);
    return old_cost - new_cost;
  };
  // Moving tour[i..i+len-1] to sit between tour[k] and tour[k+1] (k outside the run; k == npos:
  // in front of tour[0]).
  auto or_opt_gain = [&](std::size_t i, std::size_t len, std::size_t k) {
    const std::size_t first = tour[i], last = tour[i + len - 1];
    const std::size_t prev = before(i);
    const bool has_next = i + len < n;
    const double removed = cost(prev, first) + (has_next ? cost(last, tour[i + len]) : 0.0) -
                           (has_next ? cost(prev, tour[i + len]) : 0.0);
    const std::size_t at = k == Costs::npos ? Costs::npos : tour[k];
    const std::size_t after_index = k == Costs::npos ? 0 : k + 1;
    const bool has_after = after_index < n;
    const double opened = cost(at, first) + (has_after ? cost(last, tour[after_index]) : 0.0) -
                          (has_after ? cost(at, tour[after_index]) : 0.0);
    return removed - opened;
  };

  refresh(0);
  for (int pass = 0; pass < kPasses; ++pass) {
    bool changed = false;
    // 2-opt: make prev(i) -> t[j] an edge for t[j] near prev(i).
    for (std::size_t i = 0; i + 1 < n; ++i) {
      const std::size_t prev = before(i);
      const std::vector<std::size_t>& candidates = prev == Costs::npos ? near[tour[0]] : near[prev];
      for (std::size_t c : candidates) {
        const std::size_t j = pos[c];
        if (j <= i) continue;
        if (two_opt_gain(i, j) > kGain) {
          std::reverse(tour.begin() + static_cast<std::ptrdiff_t>(i), tour.begin() + static_cast<std::ptrdiff_t>(j) + 1);
          refresh(i);
          changed = true;
          break;
        }
      }
    }
    // Or-opt: put a run of 1-3 points right after one of its first point's neighbours, or first.
    for (std::size_t len = 1; len <= 3; ++len) {
      for (std::size_t i = 0; i + len <= n; ++i) {
        std::vector<std::size_t> targets;
        for (std::size_t c : near[tour[i]]) targets.push_back(pos[c]);
        targets.push_back(Costs::npos);
        for (std::size_t k : targets) {
          if (k != Costs::npos && k + 1 >= i && k < i + len) continue;  // inside or right before the run
          if (k == Costs::npos && i == 0) continue;
          if (or_opt_gain(i, len, k) <= kGain) continue;
          Tour run(tour.begin() + static_cast<std::ptrdiff_t>(i), tour.begin() + static_cast<std::ptrdiff_t>(i + len));
          tour.erase(tour.begin() + static_cast<std::ptrdiff_t>(i), tour.begin() + static_cast<std::ptrdiff_t>(i + len));
          const std::size_t insert_at = k == Costs::npos ? 0 : (k < i ? k + 1 : k + 1 - len);
          tour.insert(tour.begin() + static_cast<std::ptrdiff_t>(insert_at), run.begin(), run.end());
          refresh(std::min(i, insert_at));
          changed = true;
          break;
        }
      }
    }
    if (!changed) break;
  }
}

}  // namespace

std::vector<SweepPoint> order_for_motion(std::vector<SweepPoint> points, const gp::Rig& rig) {
  std::vector<SweepPoint> ordered, measured;
  for (SweepPoint& p : points) (p.masked ? ordered : measured).push_back(std::move(p));
  const Costs cost(rig, measured);
  Tour tour = group_sweeps(measured, rig, cost);
  if (measured.size() <= kLocalSearchMax) {
    // Each start improved, the best kept (local search ends in different local optima).
    double best = cost.tour(tour);
    const auto near = neighbour_lists(measured.size(), cost);
    for (Tour candidate : {tour, serpentine(measured), nearest_neighbour(measured.size(), cost)}) {
      improve(candidate, cost, near);
      const double c = cost.tour(candidate);
      if (c < best) {
        best = c;
        tour = std::move(candidate);
      }
    }
  }
  for (std::size_t k : tour) ordered.push_back(std::move(measured[k]));
  return ordered;
}

}  // namespace gonio::daemon
