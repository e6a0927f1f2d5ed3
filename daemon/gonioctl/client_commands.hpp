// gonioctl's client commands (see client_commands.cpp).
#pragma once

#include <CLI/CLI.hpp>

namespace gonio::cli {

// Registers the subcommands on `app`; each sets *exit_code when it runs.
void add_client_commands(CLI::App& app, int& exit_code);

}  // namespace gonio::cli
