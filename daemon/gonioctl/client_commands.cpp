#include "client_commands.hpp"

#include <signal.h>
#include <unistd.h>

#include <cmath>
#include <chrono>
#include <csignal>
#include <cstdio>
#include <fstream>
#include <iostream>
#include <memory>
#include <sstream>
#include <string>
#include <vector>

#include "api_client.hpp"

namespace gonio::cli {
namespace {

using nlohmann::json;

struct CommonOptions {
  std::string url, token_file;
  bool json_out = false;
};

void add_common_options(CLI::App* cmd, CommonOptions& o) {
  cmd->add_option("--url", o.url, "goniod's address (else GONIO_URL, the config file, http://127.0.0.1:8750)");
  cmd->add_option("--token-file", o.token_file, "goniod's token file, needed to change anything (else GONIO_TOKEN_FILE)");
  cmd->add_flag("--json", o.json_out, "print the API's JSON instead of text for people");
}

std::unique_ptr<ApiClient> connect(const CommonOptions& o) {
  return std::make_unique<ApiClient>(ClientConfig::resolve({o.url, o.token_file}));
}

// Runs a command body; ClientError becomes its exit code and a message on stderr.
template <typename Body>
std::function<void()> guarded(int& exit_code, Body body) {
  return [&exit_code, body] {
    try {
      exit_code = body();
    } catch (const ClientError& e) {
      std::cerr << "gonioctl: " << e.what() << "\n";
      exit_code = e.exit_code();
    } catch (const std::exception& e) {
      std::cerr << "gonioctl: unexpected answer from goniod: " << e.what() << "\n";
      exit_code = kExitRefused;
    }
  };
}

std::string hms(double seconds) {
  if (!std::isfinite(seconds) || seconds < 0) seconds = 0;
  const auto total = static_cast<long long>(std::llround(seconds));
  char text[32];
  std::snprintf(text, sizeof text, "%lld:%02lld:%02lld", total / 3600, (total / 60) % 60, total % 60);
  return text;
}

// Full precision: 17 significant digits round-trip a double.
std::string exact(double value) {
  char text[40];
  std::snprintf(text, sizeof text, "%.17g", value);
  return text;
}

std::string short_number(double value) {
  char text[40];
  std::snprintf(text, sizeof text, "%.4g", value);
  return text;
}

std::string str(const json& j, const char* key) {
  if (!j.is_object() || !j.contains(key)) return "";
  const auto& v = j[key];
  if (v.is_string()) return v.get<std::string>();
  if (v.is_null()) return "";
  return v.dump();
}

double num(const json& j, const char* key) {
  return j.is_object() && j.contains(key) && j[key].is_number() ? j[key].get<double>() : 0.0;
}

std::int64_t integer(const json& j, const char* key) {
  return j.is_object() && j.contains(key) && j[key].is_number() ? j[key].get<std::int64_t>() : 0;
}

std::string read_file(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw ClientError(kExitUsage, "cannot read the plan file " + path + ": check the path");
  std::stringstream text;
  text << in.rdbuf();
  return text.str();
}

// RUN arguments are run ids; checked here so a typo is a usage error, not a 404.
std::string run_path(const std::string& run) {
  if (run.empty() || run.find_first_not_of("0123456789") != std::string::npos)
    throw ClientError(kExitUsage, "RUN must be a run id (a number); `gonioctl runs` lists them, not '" + run + "'");
  return "/v1/runs/" + run;
}

bool terminal(const std::string& state) {
  return state == "completed" || state == "aborted" || state == "failed";
}

void print_plan_check(const json& plan) {
  std::cout << "points:              " << integer(plan, "points") << "\n"
            << "masked:              " << integer(plan, "masked") << "\n"
            << "dropped by symmetry: " << integer(plan, "dropped_by_symmetry") << "\n"
            << "estimated rig time:  " << hms(num(plan, "estimated_rig_time")) << " (motion "
            << hms(num(plan, "motion")) << ", settle " << hms(num(plan, "settle")) << ", integration "
            << hms(num(plan, "integration")) << ", references " << hms(num(plan, "references")) << ")\n";
}

void print_run(const json& run) {
  std::cout << "run " << integer(run, "id") << ": " << str(run, "state");
  if (!str(run, "reason").empty()) std::cout << " (" << str(run, "reason") << ")";
  std::cout << "\n"
            << "  plan:       " << str(run, "plan_name") << "\n"
            << "  progress:   " << integer(run, "cursor") << " / " << integer(run, "points") << " points, "
            << integer(run, "samples") << " samples\n"
            << "  estimated:  " << hms(num(run, "estimated_rig_time")) << " rig time\n"
            << "  created:    " << str(run, "created_at") << "\n"
            << "  updated:    " << str(run, "updated_at") << "\n"
            << "  software:   " << str(run, "software_version") << "\n";
}

// ---- run --follow ----

volatile std::sig_atomic_t g_interrupted = 0;
extern "C" void on_sigint(int) { g_interrupted = 1; }

// SIGINT sets a flag instead of killing gonioctl, for as long as this object lives. No
// SA_RESTART: a blocked read returns so the stream notices within its keep-alive second.
class SigintGuard {
 public:
  SigintGuard() {
    g_interrupted = 0;
    struct sigaction action {};
    action.sa_handler = on_sigint;
    sigemptyset(&action.sa_mask);
    action.sa_flags = 0;
    sigaction(SIGINT, &action, &previous_);
  }
  ~SigintGuard() { sigaction(SIGINT, &previous_, nullptr); }
  SigintGuard(const SigintGuard&) = delete;
  SigintGuard& operator=(const SigintGuard&) = delete;

 private:
  struct sigaction previous_ {};
};

struct Progress {
  std::int64_t done = 0, total = 0;
  double rig_time = 0, left = 0, bsdf = 0;
  bool have_bsdf = false;
  std::string state = "queued", reason;
};

std::string progress_line(const Progress& p) {
  std::string line = "[" + p.state + "] " + std::to_string(p.done) + "/" + std::to_string(p.total) +
                     " points, rig time " + hms(p.rig_time) + ", about " + hms(p.left) + " left";
  if (p.have_bsdf) line += ", last BSDF " + short_number(p.bsdf) + " 1/sr";
  if (!p.reason.empty()) line += ", " + p.reason;
  return line;
}

enum class Choice { pause, abort, detach };

Choice ask_on_interrupt() {
  if (!isatty(STDIN_FILENO)) return Choice::detach;  // scripts: Ctrl-C only detaches
  for (;;) {
    std::cerr << "\npause, abort or detach? [p/a/d] " << std::flush;
    std::string answer;
    if (!std::getline(std::cin, answer)) return Choice::detach;
    if (answer == "p" || answer == "pause") return Choice::pause;
    if (answer == "a" || answer == "abort") return Choice::abort;
    if (answer == "d" || answer == "detach") return Choice::detach;
  }
}

// Follows run `id` until it ends or the operator detaches; returns the exit code.
int follow(ApiClient& client, std::int64_t id, const CommonOptions& o) {
  const std::string path = "/v1/runs/" + std::to_string(id);
  const bool tty = isatty(STDERR_FILENO) != 0;
  Progress p;
  std::int64_t after = 0, last_printed_done = -1;
  // Events so far (the stream starts after them); the run may already have ended.
  const json so_far = client.get_all(path + "/events", "events");
  auto apply = [&](const std::string& kind, const std::string& message, const json& data) {
    if (kind == "point") {
      p.done = integer(data, "done");
      p.total = integer(data, "total");
      p.rig_time = num(data, "rig_time");
      p.left = num(data, "estimated_left");
      p.bsdf = num(data, "bsdf");
      p.have_bsdf = true;
    } else if (kind == "state" && data.is_object() && data.contains("state")) {
      p.state = str(data, "state");
      p.reason = str(data, "reason");
    } else if (kind == "fault" || kind == "estop") {
      p.reason = message;
    }
  };
  auto show = [&](const std::string& kind, const std::string& message) {
    if (o.json_out) return;
    if (tty) {
      // One line redrawn in place; notable events get a line of their own above it.
      if (kind != "point") std::cerr << "\r\033[K" << kind << ": " << message << "\n";
      std::cerr << "\r\033[K" << progress_line(p) << std::flush;
    } else if (kind != "point" || p.total == 0 || p.done == p.total ||
               (p.done - last_printed_done) * 20 >= p.total) {  // logs: at most every 5 %
      std::cerr << progress_line(p) << (kind != "point" ? " (" + message + ")" : "") << "\n";
      if (kind == "point") last_printed_done = p.done;
    }
  };
  auto handle = [&](std::int64_t event_id, const std::string& kind, const json& e) {
    after = std::max(after, event_id);
    const json data = e.contains("data") ? e["data"] : json();
    apply(kind, str(e, "message"), data);
    if (o.json_out) std::cout << e.dump() << "\n" << std::flush;
    show(kind, str(e, "message"));
  };
  if (so_far.contains("events"))
    for (const auto& e : so_far["events"]) handle(integer(e, "id"), str(e, "kind"), e);

  SigintGuard guard;
  bool aborting = false;
  // The run's state is also read on its own connection every few seconds: the follow ends on the
  // run's end whatever the stream does (a stalled or dropped stream cannot make it hang).
  ApiClient watcher(client.config());
  auto last_check = std::chrono::steady_clock::now();
  auto run_ended = [&] {
    const auto now = std::chrono::steady_clock::now();
    if (now - last_check < std::chrono::seconds(2)) return false;
    last_check = now;
    const json run = watcher.get(path).json;
    if (!terminal(str(run, "state"))) return false;
    p.state = str(run, "state");
    p.reason = str(run, "reason");
    return true;
  };
  while (!terminal(p.state)) {
    client.stream(
        "/v1/events?after=" + std::to_string(after),
        [&](std::int64_t event_id, const std::string& kind, const json& e) {
          after = std::max(after, event_id);
          if (integer(e, "run_id") != id && kind != "estop") return true;
          handle(event_id, kind, e);
          return !terminal(p.state);
        },
        [&] { return g_interrupted == 0 && !run_ended(); });
    if (!g_interrupted) continue;
    g_interrupted = 0;
    if (aborting) continue;  // an abort was asked already: wait for its end
    const Choice choice = ask_on_interrupt();
    if (choice == Choice::detach) {
      if (tty && !o.json_out) std::cerr << "\n";
      std::cerr << "detached; run " << id << " goes on (gonioctl show " << id << ")\n";
      return kExitOk;
    }
    if (choice == Choice::pause) {
      client.post(path + "/pause", json::object());
      std::cerr << "run " << id << " pausing (gonioctl resume " << id << " to go on)\n";
      return kExitOk;
    }
    client.post(path + "/abort", json::object());
    std::cerr << "aborting run " << id << "...\n";
    aborting = true;
  }
  if (tty && !o.json_out) std::cerr << "\n";
  const json run = client.get(path).json;
  if (o.json_out) {
    std::cout << run.dump() << "\n";
  } else {
    std::cout << "run " << id << " " << str(run, "state");
    if (!str(run, "reason").empty()) std::cout << " (" << str(run, "reason") << ")";
    std::cout << ": " << integer(run, "samples") << " samples of " << integer(run, "points")
              << " points, rig time " << hms(p.rig_time) << "\n";
  }
  const std::string final_state = str(run, "state");
  return final_state == "failed" || final_state == "aborted" ? kExitRunFailed : kExitOk;
}

// ---- samples as CSV ----

void print_samples_csv(const json& samples) {
  static const char* const kColumns[] = {
      "run_id", "point",  "theta_i",    "theta_o", "phi_o",   "lit_from",       "side",
      "masked", "bsdf",   "bsdf_sigma", "cos_corrected",      "raw_signal",     "raw_std",
      "gain",   "range",  "repeats",    "retries", "position_error", "rig_time", "flags",
      "flag_names", "taken_at"};
  std::string header;
  for (const char* c : kColumns) header += std::string(header.empty() ? "" : ",") + c;
  std::cout << header << "\n";
  for (const auto& s : samples) {
    std::string line;
    for (const char* c : kColumns) {
      if (!line.empty() || c != kColumns[0]) line += ",";
      const json& v = s.contains(c) ? s[c] : json();
      if (v.is_number_float()) {
        line += exact(v.get<double>());
      } else if (v.is_number() || v.is_boolean()) {
        line += v.dump();
      } else if (v.is_array()) {  // flag names, '|' separated (no commas inside a field)
        std::string joined;
        for (const auto& x : v) joined += (joined.empty() ? "" : "|") + x.get<std::string>();
        line += joined;
      } else if (v.is_string()) {
        line += v.get<std::string>();
      }
    }
    std::cout << line << "\n";
  }
}

}  // namespace

void add_client_commands(CLI::App& app, int& exit_code) {
  // Options live as long as the app: CLI11 writes into them during parse.
  static CommonOptions o;
  static std::string plan_file, run_id, format = "csv";
  static std::int64_t runs_limit = 0, runs_after = -1;
  static bool dry_run = false, follow_run = false;

  auto* run = app.add_subcommand("run", "submit a plan file to goniod (and follow it)");
  run->add_option("PLAN", plan_file, "the plan file (TOML)")->required();
  run->add_flag("--dry-run", dry_run, "check the plan against the rig and estimate it; nothing moves");
  run->add_flag("--follow", follow_run, "show live progress until the run ends (Ctrl-C: pause, abort or detach)");
  add_common_options(run, o);
  run->callback(guarded(exit_code, [] {
    const std::string text = read_file(plan_file);
    auto client = connect(o);
    const json body{{"plan_toml", text}, {"plan_name", plan_file}, {"dry_run", dry_run}};
    const json answer = client->post("/v1/runs", body).json;
    if (dry_run) {
      if (o.json_out) std::cout << answer.dump(2) << "\n";
      else print_plan_check(answer.contains("plan") ? answer["plan"] : json());
      return int{kExitOk};
    }
    const std::int64_t id = integer(answer, "id");
    if (!follow_run) {
      if (o.json_out) std::cout << answer.dump(2) << "\n";
      else {
        std::cout << "run " << id << " submitted\n";
        print_plan_check(answer.contains("plan") ? answer["plan"] : json());
      }
      return int{kExitOk};
    }
    if (!o.json_out) std::cerr << "run " << id << " submitted; following it (Ctrl-C: pause, abort or detach)\n";
    return follow(*client, id, o);
  }));

  auto* status = app.add_subcommand("status", "goniod's state and the current run's progress");
  add_common_options(status, o);
  status->callback(guarded(exit_code, [] {
    const json s = connect(o)->get("/v1/status").json;
    if (o.json_out) {
      std::cout << s.dump(2) << "\n";
      return int{kExitOk};
    }
    std::cout << "goniod " << str(s, "software_version") << ", rig " << str(s, "rig") << ": " << str(s, "state");
    if (!str(s, "reason").empty()) std::cout << " (" << str(s, "reason") << ")";
    if (s.value("estopped", false)) std::cout << " [EMERGENCY STOP: axes stopped]";
    std::cout << "\n";
    if (integer(s, "run_id") != 0) {
      std::cout << "run " << integer(s, "run_id") << ": " << integer(s, "points_done") << "/"
                << integer(s, "points_total") << " points, rig time " << hms(num(s, "rig_time")) << ", about "
                << hms(num(s, "estimated_left")) << " left";
      if (integer(s, "last_point") >= 0) std::cout << ", last BSDF " << short_number(num(s, "last_bsdf")) << " 1/sr";
      std::cout << "\n";
    }
    return int{kExitOk};
  }));

  auto* runs = app.add_subcommand("runs", "list the runs goniod knows, a page at a time");
  runs->add_option("--limit", runs_limit, "runs per page (goniod's default 100, at most 1000)")
      ->check(CLI::Range(std::int64_t{1}, std::int64_t{1000}));
  runs->add_option("--after", runs_after, "list the runs after this run id (the 'next' a page ends with)")
      ->check(CLI::NonNegativeNumber);
  add_common_options(runs, o);
  runs->callback(guarded(exit_code, [] {
    std::string query;
    if (runs_limit > 0) query += "limit=" + std::to_string(runs_limit);
    if (runs_after >= 0) query += (query.empty() ? "" : "&") + std::string("after=") + std::to_string(runs_after);
    const json r = connect(o)->get("/v1/runs" + (query.empty() ? "" : "?" + query)).json;
    if (o.json_out) {
      std::cout << r.dump(2) << "\n";
      return int{kExitOk};
    }
    const json next = r.value("next", json());
    std::printf("%6s  %-10s  %15s  %9s  %-20s  %s\n", "RUN", "STATE", "POINTS", "EST.TIME", "CREATED", "PLAN");
    for (const auto& x : r.value("runs", json::array())) {
      const std::string points = std::to_string(integer(x, "cursor")) + "/" + std::to_string(integer(x, "points"));
      std::printf("%6lld  %-10s  %15s  %9s  %-20s  %s\n", static_cast<long long>(integer(x, "id")),
                  str(x, "state").c_str(), points.c_str(), hms(num(x, "estimated_rig_time")).c_str(),
                  str(x, "created_at").c_str(), str(x, "plan_name").c_str());
    }
    // Stdout stays the table; where the next page starts goes to stderr.
    if (next.is_number_integer())
      std::cerr << "more runs follow: gonioctl runs --after " << next.get<std::int64_t>()
                << (runs_limit > 0 ? " --limit " + std::to_string(runs_limit) : std::string()) << "\n";
    return int{kExitOk};
  }));

  auto* show = app.add_subcommand("show", "one run: state, progress, plan");
  show->add_option("RUN", run_id, "run id")->required();
  add_common_options(show, o);
  show->callback(guarded(exit_code, [] {
    const json r = connect(o)->get(run_path(run_id)).json;
    if (o.json_out) std::cout << r.dump(2) << "\n";
    else print_run(r);
    return int{kExitOk};
  }));

  for (const char* verb : {"pause", "resume", "abort"}) {
    const std::string name = verb;
    auto* cmd = app.add_subcommand(name, name == "pause"    ? "pause a run now (the point in flight is measured again on resume)"
                                         : name == "resume" ? "resume a paused or suspended run"
                                                            : "abort a run (its samples stay stored)");
    cmd->add_option("RUN", run_id, "run id")->required();
    add_common_options(cmd, o);
    cmd->callback(guarded(exit_code, [name] {
      const json r = connect(o)->post(run_path(run_id) + "/" + name, json::object()).json;
      if (o.json_out) std::cout << r.dump(2) << "\n";
      else std::cout << "run " << run_id << ": " << name << " accepted\n";
      return int{kExitOk};
    }));
  }

  auto* estop = app.add_subcommand("estop", "emergency stop: stop every axis now, pause the run");
  add_common_options(estop, o);
  estop->callback(guarded(exit_code, [] {
    // A stop some controller did not confirm is an error reply (502): ClientError prints goniod's
    // message, which names each such axis and says to stop it by hand.
    const json r = connect(o)->post("/v1/estop", json::object()).json;
    if (o.json_out) {
      std::cout << r.dump(2) << "\n";
      return int{kExitOk};
    }
    for (const auto& a : r.value("axes", json::array()))
      std::cout << str(a, "axis") << ": stopped (confirmed by " << str(a, "controller") << ")\n";
    std::cout << "emergency stop: every axis confirmed its stop";
    if (integer(r, "run_id") > 0) std::cout << "; run " << integer(r, "run_id") << " is " << str(r, "run_state");
    std::cout << "\nthe axes refuse motion until a run is resumed (gonioctl resume RUN), which homes them again\n";
    return int{kExitOk};
  }));

  auto* samples = app.add_subcommand("samples", "a run's stored samples (CSV or JSON)");
  samples->add_option("RUN", run_id, "run id")->required();
  samples->add_option("--format", format, "csv (default) or json")->check(CLI::IsMember({"csv", "json"}));
  add_common_options(samples, o);
  samples->callback(guarded(exit_code, [] {
    const json r = connect(o)->get_all(run_path(run_id) + "/samples", "samples");
    if (o.json_out || format == "json") std::cout << r.dump(2) << "\n";
    else print_samples_csv(r.value("samples", json::array()));
    return int{kExitOk};
  }));

  auto* events = app.add_subcommand("events", "a run's event log");
  events->add_option("RUN", run_id, "run id")->required();
  add_common_options(events, o);
  events->callback(guarded(exit_code, [] {
    const json r = connect(o)->get_all(run_path(run_id) + "/events", "events");
    if (o.json_out) {
      std::cout << r.dump(2) << "\n";
      return int{kExitOk};
    }
    for (const auto& e : r.value("events", json::array()))
      std::cout << integer(e, "id") << "  " << str(e, "at") << "  " << str(e, "kind") << "  " << str(e, "message")
                << "\n";
    return int{kExitOk};
  }));
}

}  // namespace gonio::cli
