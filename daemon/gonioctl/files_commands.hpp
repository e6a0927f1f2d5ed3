// gonioctl's files commands (see files_commands.cpp).
#pragma once

#include <CLI/CLI.hpp>

namespace gonio::cli {

// Registers the subcommands on `app`; each sets *exit_code when it runs.
void add_files_commands(CLI::App& app, int& exit_code);

}  // namespace gonio::cli
