// gonioctl's HTTP client for goniod's API (docs/api.md), shared by every command family that
// talks to the daemon. Errors become ClientError with an exit code a script can rely on
// (docs/cli.md, "Exit codes").
#pragma once

#include <cstdint>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>

#include <nlohmann/json.hpp>

namespace gonio::cli {

// Exit codes of every gonioctl command that talks to goniod.
enum ExitCode : int {
  kExitOk = 0,
  kExitRefused = 1,       // goniod answered 4xx/5xx; its message is printed
  kExitUsage = 2,         // bad arguments (also CLI11's parse errors)
  kExitUnreachable = 3,   // cannot connect to goniod
  kExitUnauthorized = 4,  // 401: missing/wrong token
  kExitRunFailed = 5,     // run --follow: the run ended failed or aborted
};

// An error carrying the exit code to return and a message for stderr.
class ClientError : public std::runtime_error {
 public:
  ClientError(int exit_code, const std::string& message)
      : std::runtime_error(message), exit_code_(exit_code) {}
  int exit_code() const { return exit_code_; }

 private:
  int exit_code_;
};

// Where goniod is and which token to send. Each field is taken from the first source that sets
// it: the flags, the environment (GONIO_URL, GONIO_TOKEN_FILE), the config file
// ($XDG_CONFIG_HOME/gonio/gonioctl.toml, else ~/.config/gonio/gonioctl.toml; keys url and
// token_file), else the default url http://127.0.0.1:8750 and no token.
struct ClientConfig {
  std::string url;         // e.g. http://127.0.0.1:8750
  std::string token_file;  // path, empty if none was configured
  std::string token;       // the file's contents (trimmed), read lazily by ApiClient for writes

  struct Flags {
    std::string url;         // --url, empty if not given
    std::string token_file;  // --token-file, empty if not given
  };
  // Throws ClientError(kExitUsage) for a malformed url or config file.
  static ClientConfig resolve(const Flags& flags);
  // Same, with the environment and config path given (for tests); `env` returns "" for unset.
  static ClientConfig resolve(const Flags& flags, const std::function<std::string(const char*)>& env);
};

struct Result {
  int status = 0;       // HTTP status
  nlohmann::json json;  // the body parsed (null if empty or not JSON)
};

class ApiClient {
 public:
  explicit ApiClient(ClientConfig config);
  ~ApiClient();
  ApiClient(const ApiClient&) = delete;
  ApiClient& operator=(const ApiClient&) = delete;

  // 2xx -> Result. Otherwise throws ClientError: unreachable -> kExitUnreachable (says how to
  // start goniod), 401 -> kExitUnauthorized (names the token file), other -> kExitRefused with
  // goniod's message.
  Result get(const std::string& path);
  // Every page of a paged list (GET /v1/runs, /v1/runs/{id}/samples, /events; docs/api.md,
  // "Pages"): follows `next` until it is null and returns the first page's body with `key`
  // holding every row in order and `next` null. Throws ClientError like get(), and kExitRefused
  // when goniod's `next` does not move forward.
  nlohmann::json get_all(const std::string& path, const std::string& key);
  // POSTs need the token: reads it from config.token_file if config.token is empty.
  Result post(const std::string& path, const nlohmann::json& body);

  // GET an SSE stream (e.g. /v1/events?after=N); calls on_event(id, kind, data) for each event;
  // stops when on_event or keep_going returns false (keep_going is polled at least once a
  // second, on each keep-alive). Throws ClientError like get().
  void stream(const std::string& path,
              const std::function<bool(std::int64_t id, const std::string& kind,
                                       const nlohmann::json& data)>& on_event,
              const std::function<bool()>& keep_going);

  const ClientConfig& config() const { return config_; }

 private:
  struct Impl;
  std::string bearer();
  Result check(int status, const std::string& body, const std::string& what);
  ClientConfig config_;
  std::unique_ptr<Impl> impl_;
};

}  // namespace gonio::cli
