// A run's states and the transitions between them: one enum each and one table (docs/api.md
// shows it). The store applies a transition as one compare-and-set (Store::transition), so a
// command that races another (an abort against the scheduler's start) is either applied or
// refused with the state it found, never overwritten afterwards.
#pragma once

#include <optional>
#include <string>
#include <vector>

namespace gonio::daemon {

enum class RunState { queued, running, paused, suspended, completed, aborted, failed };
enum class RunTransition { start, pause, resume, suspend, complete, abort, fail };

struct TransitionRule {
  RunTransition transition;
  std::vector<RunState> from;  // the states it may leave
  RunState to;
  const char* meaning;         // one line for docs/api.md and messages
};

const std::vector<TransitionRule>& transition_table();  // the one table, in RunTransition order
const TransitionRule& rule_of(RunTransition t);

const char* to_string(RunState s);
std::optional<RunState> run_state_from_string(const std::string& name);
const char* to_string(RunTransition t);
bool is_terminal(RunState s);  // completed, aborted, failed: no transition leaves them

}  // namespace gonio::daemon
