// SHIM (lead's worktree only): replaced by wt/store's run_state.hpp at merge.
#pragma once
#include <optional>
#include <string>
#include <vector>
namespace gonio::daemon {
enum class RunState { queued, running, paused, suspended, completed, aborted, failed };
enum class RunTransition { start, pause, resume, suspend, complete, abort, fail };
struct TransitionRule {
  RunTransition transition;
  std::vector<RunState> from;
  RunState to;
  const char* meaning;
};
const std::vector<TransitionRule>& transition_table();
const TransitionRule& rule_of(RunTransition t);
const char* to_string(RunState s);
std::optional<RunState> run_state_from_string(const std::string&);
const char* to_string(RunTransition t);
bool is_terminal(RunState s);
}  // namespace gonio::daemon
