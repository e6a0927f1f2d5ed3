// gonioctl's offline planning command (see plan_commands.cpp).
#pragma once

#include <CLI/CLI.hpp>

namespace gonio::cli {

// Registers `gonioctl plan` on `app`; it sets *exit_code when it runs.
void add_plan_commands(CLI::App& app, int& exit_code);

}  // namespace gonio::cli
