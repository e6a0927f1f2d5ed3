#include "fit_commands.hpp"

namespace gonio::cli {

void add_fit_commands(CLI::App& app, int& exit_code) {
  (void)app;
  (void)exit_code;
}

}  // namespace gonio::cli
