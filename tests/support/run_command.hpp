// Runs a program to completion for a test: argv, text on its stdin, stdout and stderr captured.
#pragma once

#include <string>
#include <vector>

namespace gonio::test {

struct CommandResult {
  int exit_code = -1;  // -1: killed by a signal
  std::string out, err;
};

// Throws std::runtime_error if the program cannot be started.
CommandResult run_command(const std::vector<std::string>& argv, const std::string& input = "");

}  // namespace gonio::test
