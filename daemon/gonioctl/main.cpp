// gonioctl: the operator's command line for goniod and the offline physics tools.
#include <CLI/CLI.hpp>

#include <cstdio>

#include "gonio/protocol/version.hpp"
#include "client_commands.hpp"
#include "files_commands.hpp"
#include "fit_commands.hpp"
#include "physics_commands.hpp"
#include "plan_commands.hpp"

int main(int argc, char** argv) {
  CLI::App app{"gonioctl: operate a gonio rig and check the microfacet physics"};
  app.set_version_flag("--version", std::string("gonioctl ") + gonio::protocol::kSoftwareVersion);
  app.require_subcommand(1);
  int exit_code = 0;
  gonio::cli::add_physics_commands(app, exit_code);
  gonio::cli::add_client_commands(app, exit_code);
  gonio::cli::add_fit_commands(app, exit_code);
  gonio::cli::add_files_commands(app, exit_code);
  gonio::cli::add_plan_commands(app, exit_code);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    // CLI11 prints the message and usage; bad arguments exit 2 like other Unix tools.
    const int code = app.exit(e);
    return code == 0 ? 0 : 2;
  }
  return exit_code;
}
