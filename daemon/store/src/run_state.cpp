#include "gonio/daemon/run_state.hpp"

#include <array>
#include <cstddef>

namespace gonio::daemon {
namespace {

constexpr std::array<const char*, 7> kStateNames = {"queued",    "running", "paused", "suspended",
                                                     "completed", "aborted", "failed"};
constexpr std::array<const char*, 7> kTransitionNames = {"start",    "pause", "resume", "suspend",
                                                         "complete", "abort", "fail"};

}  // namespace

const std::vector<TransitionRule>& transition_table() {
  using S = RunState;
  using T = RunTransition;
  static const std::vector<TransitionRule> table = {
      {T::start, {S::queued}, S::running, "the scheduler takes a queued run"},
      {T::pause, {S::queued, S::running}, S::paused, "the operator, or the emergency stop, holds the run"},
      {T::resume, {S::paused, S::suspended}, S::running, "the operator continues a held run at its cursor"},
      {T::suspend, {S::running}, S::suspended, "a device or store fault holds the run until it is resumed"},
      {T::complete, {S::running}, S::completed, "every planned point is stored"},
      {T::abort, {S::queued, S::running, S::paused, S::suspended}, S::aborted,
       "the operator ends the run; its samples stay stored"},
      {T::fail, {S::queued, S::running, S::paused, S::suspended}, S::failed,
       "the stored plan no longer parses"},
  };
  return table;
}

const TransitionRule& rule_of(RunTransition t) {
  // The table lists the transitions in enum order (a test checks it), so the index is the enum.
  return transition_table().at(static_cast<std::size_t>(t));
}

const char* to_string(RunState s) { return kStateNames.at(static_cast<std::size_t>(s)); }

std::optional<RunState> run_state_from_string(const std::string& name) {
  for (std::size_t k = 0; k < kStateNames.size(); ++k)
    if (name == kStateNames[k]) return static_cast<RunState>(k);
  return std::nullopt;
}

const char* to_string(RunTransition t) { return kTransitionNames.at(static_cast<std::size_t>(t)); }

bool is_terminal(RunState s) {
  return s == RunState::completed || s == RunState::aborted || s == RunState::failed;
}

}  // namespace gonio::daemon
