#include "client_commands.hpp"

namespace gonio::cli {

void add_client_commands(CLI::App& app, int& exit_code) {
  (void)app;
  (void)exit_code;
}

}  // namespace gonio::cli
