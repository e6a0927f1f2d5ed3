// goniod: the gonio control and acquisition daemon. Initialises in dependency order (rig file,
// token, store, devices, engine, API), finalises in reverse; signals are taken by one thread with
// sigwait, so no handler does more than the kernel's own bookkeeping (design.md example 8).
#include <filesystem>
#include <CLI/CLI.hpp>
#include <pthread.h>
#include <signal.h>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <arpa/inet.h>
#include <netdb.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cstdint>
#include <chrono>
#include <condition_variable>
#include <cstdio>
#include <fstream>
#include <mutex>
#include <nlohmann/json.hpp>
#include <thread>

#include "api.hpp"
#include "events.hpp"
#include "fitter.hpp"
#include "gonio/daemon/database_lock.hpp"
#include "gonio/daemon/store.hpp"
#include "gonio/protocol/rig.hpp"
#include "gonio/protocol/version.hpp"
#include "hardware.hpp"
#include "rig_checks.hpp"
#include "scheduler.hpp"

#if GONIO_HAVE_SYSTEMD
#include <systemd/sd-daemon.h>
#endif

namespace {

// Reads the bearer token; refuses a file that its group or others may read or write (chmod 600
// fixes it), a missing or unreadable one, and a token too short to resist guessing.
std::string read_token(const std::string& path) {
  const std::string create = "'(umask 077; head -c 32 /dev/urandom | base64 > " + path + ")'";
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0)
    throw std::runtime_error("token file " + path + " does not exist: create it with " + create);
  if (!S_ISREG(st.st_mode)) throw std::runtime_error("token file " + path + " is not a regular file: create it with " + create);
  if (st.st_mode & (S_IRWXG | S_IRWXO)) {
    char mode[8];
    std::snprintf(mode, sizeof mode, "%03o", static_cast<unsigned>(st.st_mode & 0777));
    throw std::runtime_error("token file " + path + " has mode " + mode +
                             ": its group or others may read it; run 'chmod 600 " + path + "'");
  }
  std::ifstream in(path);
  if (!in) throw std::runtime_error("token file " + path + " cannot be read by this user: 'chown' it to goniod's user, mode 600");
  std::string token;
  std::getline(in, token);
  while (!token.empty() && (token.back() == '\r' || token.back() == ' ' || token.back() == '\t')) token.pop_back();
  if (token.size() < 16)
    throw std::runtime_error("the token in " + path + " is " + std::to_string(token.size()) +
                             " characters, fewer than 16: write a longer one with " + create);
  return token;
}

// systemd readiness and watchdog (Type=notify, WatchdogSec=). Without libsystemd, or when not
// started by systemd (no NOTIFY_SOCKET), every call does nothing.
class SystemdNotifier {
 public:
  SystemdNotifier() = default;
  SystemdNotifier(const SystemdNotifier&) = delete;
  SystemdNotifier& operator=(const SystemdNotifier&) = delete;
  ~SystemdNotifier() { stop_watchdog(); }

  void ready() {
#if GONIO_HAVE_SYSTEMD
    ::sd_notify(0, "READY=1\nSTATUS=serving the API");
    uint64_t usec = 0;
    if (::sd_watchdog_enabled(0, &usec) > 0 && usec > 0) {
      // Ping at half the interval, as sd_watchdog_enabled(3) recommends, so one late ping is harmless.
      const auto period = std::chrono::microseconds(usec / 2);
      watchdog_ = std::thread([this, period] {
        std::unique_lock lock(mutex_);
        while (!stopping_) {
          ::sd_notify(0, "WATCHDOG=1");
          wake_.wait_for(lock, period, [this] { return stopping_; });
        }
      });
    }
#endif
  }

  void stopping() {
#if GONIO_HAVE_SYSTEMD
    ::sd_notify(0, "STOPPING=1");
#endif
    stop_watchdog();
  }

 private:
  void stop_watchdog() {
    {
      std::lock_guard lock(mutex_);
      stopping_ = true;
    }
    wake_.notify_all();
    if (watchdog_.joinable()) watchdog_.join();
  }

  std::mutex mutex_;
  std::condition_variable wake_;
  bool stopping_ = false;
  std::thread watchdog_;
};

// Whether `host` names this machine's loopback only: 127.0.0.0/8, ::1, or a name that resolves to
// nothing else ("localhost"). 0.0.0.0 and :: are every interface.
bool is_loopback(const std::string& host) {
  addrinfo hints{};
  hints.ai_family = AF_UNSPEC;
  hints.ai_socktype = SOCK_STREAM;
  addrinfo* found = nullptr;
  if (::getaddrinfo(host.c_str(), nullptr, &hints, &found) != 0 || !found) return false;
  bool loopback = true;
  for (addrinfo* a = found; a; a = a->ai_next) {
    if (a->ai_family == AF_INET) {
      const auto* in = reinterpret_cast<const sockaddr_in*>(a->ai_addr);
      loopback = loopback && (ntohl(in->sin_addr.s_addr) >> 24) == 127;
    } else if (a->ai_family == AF_INET6) {
      const auto* in6 = reinterpret_cast<const sockaddr_in6*>(a->ai_addr);
      loopback = loopback && IN6_IS_ADDR_LOOPBACK(&in6->sin6_addr);
    } else {
      loopback = false;
    }
  }
  ::freeaddrinfo(found);
  return loopback;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"goniod: gonio control and acquisition daemon"};
  std::string rig_path, db_path, listen, token_file;
  double time_scale = 1.0;
  app.add_option("--rig", rig_path, "rig file (TOML)")->required();
  app.add_option("--db", db_path, "SQLite database (created if missing)");
  app.add_option("--listen", listen, "HOST:PORT for the API (default: the rig file's [api] listen; port 0 picks one)");
  app.add_option("--token-file", token_file, "file holding the bearer token (mode 600)");
  app.add_option("--time-scale", time_scale,
                 "rig seconds per wall second: 1 on hardware; gonio-sim's --time-scale on a simulated rig")
      ->check(CLI::Range(1e-3, 1e4));
  bool allow_remote = false;
  app.add_flag("--allow-remote", allow_remote,
               "allow --listen on an address other than loopback (prints who can then reach the rig; "
               "put a TLS proxy in front: docs/install.md)");
  app.set_version_flag("--version", std::string("goniod ") + gonio::protocol::kSoftwareVersion);
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    return app.exit(e) == 0 ? 0 : 2;
  }

  auto logger = spdlog::stderr_color_mt("goniod");
  spdlog::set_default_logger(logger);
  spdlog::set_pattern("%Y-%m-%dT%H:%M:%S.%e %^%l%$ %v");

  // Block the stop signals in every thread; one thread waits for them.
  sigset_t stop_signals;
  sigemptyset(&stop_signals);
  sigaddset(&stop_signals, SIGINT);
  sigaddset(&stop_signals, SIGTERM);
  pthread_sigmask(SIG_BLOCK, &stop_signals, nullptr);
  ::signal(SIGPIPE, SIG_IGN);  // a client that goes away is a write error, not our death

  gonio::protocol::Rig rig;
  try {
    rig = gonio::protocol::load_rig(rig_path);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "goniod: %s\n", e.what());
    return 2;
  }
  // What the text alone cannot tell (host names, links to devices): before anything connects.
  if (const std::string clash = gonio::goniod::check_distinct_controllers(rig); !clash.empty()) {
    std::fprintf(stderr, "goniod: %s: %s\n", rig_path.c_str(), clash.c_str());
    return 2;
  }
  // Paths from the rig file are relative to the rig file (not to wherever goniod was started);
  // paths given as flags are relative to the working directory, as any command's.
  const auto beside_rig = [&](const std::string& path) {
    const std::filesystem::path p(path);
    return p.is_relative() ? (std::filesystem::path(rig_path).parent_path() / p).string() : path;
  };
  if (db_path.empty()) db_path = beside_rig(rig.storage.path);
  if (listen.empty()) listen = rig.api.listen;
  if (token_file.empty()) token_file = beside_rig(rig.api.token_file);

  std::string token;
  gonio::protocol::HostPort where;
  try {
    token = read_token(token_file);
    where = gonio::protocol::split_host_port(listen);
    if (!is_loopback(where.host)) {
      if (!allow_remote)
        throw std::runtime_error("--listen " + listen +
                                 " is not a loopback address: anyone who can reach it could read the rig's data, "
                                 "and the token travels in clear text. Listen on 127.0.0.1 behind a TLS proxy "
                                 "(docs/install.md), or add --allow-remote if you mean it");
      std::fprintf(stderr,
                   "goniod: WARNING: listening on %s: every host that can reach this address on port %d can read "
                   "the runs and the rig, and whoever holds the token can move the axes; the token and the data "
                   "travel unencrypted. Put a TLS proxy in front (docs/install.md) or a firewall around it.\n",
                   listen.c_str(), where.port);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "goniod: %s\n", e.what());
    return 2;
  }

  try {
    gonio::daemon::DatabaseLock db_lock(db_path);  // one goniod per database; before the store opens it
    gonio::daemon::Store store(db_path);
    gonio::goniod::Hardware hardware(rig, [](gonio::drivers::LogLevel level, const std::string& m) {
      switch (level) {
        case gonio::drivers::LogLevel::debug: spdlog::debug("{}", m); break;
        case gonio::drivers::LogLevel::info: spdlog::info("{}", m); break;
        case gonio::drivers::LogLevel::warning: spdlog::warn("{}", m); break;
        case gonio::drivers::LogLevel::error: spdlog::error("{}", m); break;
      }
    }, time_scale);
    gonio::goniod::EventHub hub;
    // Every event in one sequence (events.hpp); the log line and the fitter see each in order.
    gonio::goniod::Fitter* fitter_of_events = nullptr;
    gonio::goniod::EventLog events(store, hub, [&fitter_of_events](const gonio::daemon::EventRecord& e) {
      spdlog::info("run {}: {}: {}", e.run_id, e.kind, e.message);
      // A run's completion (its "completed" state event) queues the fit its plan's [fit] asks for.
      if (fitter_of_events) fitter_of_events->on_event(e);
    });
    // Fits run on their own thread.
    gonio::goniod::Fitter fitter(store, events, gonio::protocol::kSoftwareVersion);
    fitter_of_events = &fitter;
    gonio::goniod::SchedulerOptions options;
    options.time_scale = time_scale;
    gonio::goniod::Scheduler scheduler(rig, hardware, store, events, options);
    gonio::goniod::Api api(rig, store, scheduler, hub, fitter, token);
    const int port = api.bind(where.host, where.port);
    fitter.start();
    scheduler.start();

    std::thread signals([&] {
      int sig = 0;
      sigwait(&stop_signals, &sig);
      spdlog::info("signal {}: stopping (the point in flight is stored or re-taken on restart)", sig);
      api.stop();
    });
    std::printf("%s\n", nlohmann::json{{"ready", true},
                                       {"listen", where.host + ":" + std::to_string(port)},
                                       {"pid", ::getpid()},
                                       {"db", db_path}}
                            .dump()
                            .c_str());
    std::fflush(stdout);
    SystemdNotifier systemd;
    systemd.ready();
    spdlog::info("goniod {} serving {} on {}:{}", gonio::protocol::kSoftwareVersion, rig.name, where.host, port);
    api.serve();
    systemd.stopping();
    scheduler.shutdown();
    fitter.stop();  // after the scheduler: no completion can queue a fit any more
    if (signals.joinable()) {
      pthread_kill(signals.native_handle(), SIGTERM);  // wakes sigwait if the API stopped by itself
      signals.join();
    }
    spdlog::info("goniod stopped");
  } catch (const std::exception& e) {
    spdlog::error("{}", e.what());
    return 1;
  }
  return 0;
}
