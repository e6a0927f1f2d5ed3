// gonioctl's offline physics commands: eval, sample, albedo, aperture, report. They read and write
// CSV (one record a line, full double precision) so the physics can be checked from outside.
#pragma once

#include <CLI/CLI.hpp>

namespace gonio::cli {

// Registers the offline subcommands on `app`; each sets `exit_code` when it runs.
void add_physics_commands(CLI::App& app, int& exit_code);

}  // namespace gonio::cli
