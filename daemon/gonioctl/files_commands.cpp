#include "files_commands.hpp"

namespace gonio::cli {

void add_files_commands(CLI::App& app, int& exit_code) {
  (void)app;
  (void)exit_code;
}

}  // namespace gonio::cli
