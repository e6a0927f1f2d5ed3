#include "api.hpp"

#include <httplib.h>

#include <algorithm>
#include <chrono>

#include "gonio/daemon/fit_input.hpp"
#include "gonio/protocol/version.hpp"

namespace gonio::goniod {
namespace {

namespace gp = gonio::protocol;
using nlohmann::json;

constexpr size_t kMaxBody = 1 << 20;  // a plan is a few kB: 1 MiB is generous

void send(httplib::Response& res, int status, const json& body) {
  res.status = status;
  res.set_content(body.dump(), "application/json");
}

void send_error(httplib::Response& res, gp::ErrorCode code, const std::string& message) {
  send(res, gp::http_status(code), gp::to_json(gp::ErrorMessage{code, message}));
}

std::vector<std::string> flag_names(std::uint32_t flags) {
  std::vector<std::string> out;
  const std::pair<std::uint32_t, const char*> names[] = {
      {daemon::kFlagOverload, "overload"},     {daemon::kFlagBelowFloor, "below_floor"},
      {daemon::kFlagRetaken, "retaken"},       {daemon::kFlagPositionError, "position_error"},
      {daemon::kFlagFaulted, "faulted"},       {daemon::kFlagMasked, "masked"}};
  for (const auto& [bit, name] : names)
    if (flags & bit) out.emplace_back(name);
  return out;
}

gp::RunMessage to_message(const daemon::RunRecord& r, bool with_plan) {
  gp::RunMessage m;
  m.id = r.id;
  m.state = daemon::to_string(r.state);
  m.reason = r.reason;
  m.plan_name = r.plan_name;
  m.created_at = r.created_at;
  m.updated_at = r.updated_at;
  m.software_version = r.software_version;
  m.cursor = r.cursor;
  m.points = r.point_count;
  m.samples = r.sample_count;
  m.estimated_rig_time = r.estimated_rig_time;
  if (with_plan) m.plan_toml = r.plan_toml;
  return m;
}

// Constant-time comparison: the token's length leaks, its content does not.
bool same_token(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t k = 0; k < a.size(); ++k) diff |= static_cast<unsigned char>(a[k] ^ b[k]);
  return diff == 0;
}

std::optional<std::int64_t> run_id(const httplib::Request& req) {
  try {
    size_t used = 0;
    const std::string text = req.matches[1];
    const long long v = std::stoll(text, &used);
    if (used != text.size() || v <= 0) return std::nullopt;
    return v;
  } catch (...) {
    return std::nullopt;
  }
}

}  // namespace

gp::EventMessage to_message(const daemon::EventRecord& e) {
  gp::EventMessage m;
  m.id = e.id;
  m.run_id = e.run_id;
  m.at = e.at.empty() ? "" : e.at;
  m.kind = e.kind;
  m.message = e.message;
  m.data = json::parse(e.data_json.empty() ? "{}" : e.data_json, nullptr, false);
  if (m.data.is_discarded()) m.data = json::object();
  return m;
}

void EventHub::publish(const daemon::EventRecord& event) {
  {
    std::lock_guard lock(mutex_);
    recent_.push_back(to_message(event));
    while (recent_.size() > 4096) recent_.pop_front();
  }
  changed_.notify_all();
}

std::vector<gp::EventMessage> EventHub::wait_after(std::int64_t after, int wait_ms) {
  std::unique_lock lock(mutex_);
  auto newer = [&] { return closed_ || (!recent_.empty() && recent_.back().id > after); };
  changed_.wait_for(lock, std::chrono::milliseconds(wait_ms), newer);
  std::vector<gp::EventMessage> out;
  for (const auto& e : recent_)
    if (e.id > after) out.push_back(e);
  return out;
}

void EventHub::close() {
  {
    std::lock_guard lock(mutex_);
    closed_ = true;
  }
  changed_.notify_all();
}

Api::Api(const gp::Rig& rig, daemon::Store& store, Engine& engine, EventHub& hub, std::string token)
    : rig_(rig), store_(store), engine_(engine), hub_(hub), token_(std::move(token)),
      server_(std::make_unique<httplib::Server>()) {
  httplib::Server& s = *server_;
  s.set_payload_max_length(kMaxBody);
  s.set_exception_handler([](const httplib::Request&, httplib::Response& res, std::exception_ptr ep) {
    std::string what = "unexpected error";
    try {
      if (ep) std::rethrow_exception(ep);
    } catch (const std::exception& e) {
      what = e.what();
    } catch (...) {
    }
    send_error(res, gp::ErrorCode::internal, what + " (goniod keeps running; see its log)");
  });
  s.set_error_handler([](const httplib::Request& req, httplib::Response& res) {
    if (!res.body.empty()) return;
    if (res.status == 404)
      send_error(res, gp::ErrorCode::not_found, "no such endpoint: " + req.method + " " + req.path + " (see docs/api.md)");
    else if (res.status == 413)
      send_error(res, gp::ErrorCode::too_large, "request body larger than 1 MiB");
    else if (res.status == 400)
      send_error(res, gp::ErrorCode::bad_request, "malformed HTTP request");
  });
  // Writes need the token; reads do not.
  s.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    if (req.method == "GET" || req.method == "HEAD") return httplib::Server::HandlerResponse::Unhandled;
    const std::string header = req.get_header_value("Authorization");
    const std::string prefix = "Bearer ";
    if (header.rfind(prefix, 0) != 0 || !same_token(header.substr(prefix.size()), token_)) {
      send_error(res, gp::ErrorCode::unauthorized,
                 "missing or wrong bearer token: send 'Authorization: Bearer <token>' with the "
                 "contents of goniod's token file");
      return httplib::Server::HandlerResponse::Handled;
    }
    return httplib::Server::HandlerResponse::Unhandled;
  });

  s.Get("/v1/status", [this](const httplib::Request&, httplib::Response& res) {
    const EngineStatus st = engine_.status();
    gp::StatusMessage m;
    m.software_version = gp::kSoftwareVersion;
    m.rig = rig_.name;
    m.state = st.state;
    m.run_id = st.run_id;
    m.points_done = st.points_done;
    m.points_total = st.points_total;
    m.rig_time = st.rig_time;
    m.estimated_left = st.estimated_left;
    m.last_bsdf = st.last_bsdf;
    m.last_point = st.last_point;
    m.reason = st.reason;
    m.estopped = st.estopped;
    send(res, 200, m);
  });
  s.Get("/v1/rig", [this](const httplib::Request&, httplib::Response& res) { send(res, 200, gp::to_json(rig_)); });
  s.Get("/v1/runs", [this](const httplib::Request&, httplib::Response& res) {
    json list = json::array();
    for (const auto& r : store_.runs()) list.push_back(to_message(r, false));
    send(res, 200, json{{"runs", list}});
  });
  s.Get(R"(/v1/runs/([^/]+))", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = run_id(req);
    const auto run = id ? store_.run(*id) : std::nullopt;
    if (!run) return send_error(res, gp::ErrorCode::not_found, "no run " + std::string(req.matches[1]) + " (gonioctl runs lists them)");
    send(res, 200, to_message(*run, true));
  });
  s.Get(R"(/v1/runs/([^/]+)/samples)", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = run_id(req);
    const auto run = id ? store_.run(*id) : std::nullopt;
    if (!run) return send_error(res, gp::ErrorCode::not_found, "no run " + std::string(req.matches[1]));
    const auto points = store_.planned_points(*id);
    json list = json::array();
    for (const auto& x : store_.samples(*id)) {
      gp::SampleMessage m;
      m.run_id = x.run_id;
      m.point = x.point_index;
      if (x.point_index >= 0 && static_cast<size_t>(x.point_index) < points.size()) {
        const auto& p = points[static_cast<size_t>(x.point_index)];
        m.theta_i = p.theta_i;
        m.theta_o = p.theta_o;
        m.phi_o = p.phi_o;
        m.lit_from = p.lit_from;
        m.side = p.side;
        m.masked = p.masked;
      }
      m.bsdf = x.bsdf;
      m.bsdf_sigma = x.bsdf_sigma;
      m.cos_corrected = x.cos_corrected;
      m.raw_signal = x.raw_signal;
      m.raw_std = x.raw_std;
      m.gain = x.gain;
      m.range = x.range;
      m.repeats = x.repeats;
      m.retries = x.retries;
      m.position_error = x.position_error;
      m.rig_time = x.rig_time;
      m.flags = x.flags;
      m.flag_names = flag_names(x.flags);
      m.readback = json::parse(x.readback_json, nullptr, false);
      if (m.readback.is_discarded()) m.readback = json::object();
      m.taken_at = x.taken_at;
      list.push_back(m);
    }
    send(res, 200, json{{"run_id", *id}, {"samples", list}});
  });
  s.Get(R"(/v1/runs/([^/]+)/events)", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = run_id(req);
    if (!id || !store_.run(*id)) return send_error(res, gp::ErrorCode::not_found, "no run " + std::string(req.matches[1]));
    json list = json::array();
    for (const auto& e : store_.events(*id)) list.push_back(to_message(e));
    send(res, 200, json{{"run_id", *id}, {"events", list}});
  });
  s.Post("/v1/runs", [this](const httplib::Request& req, httplib::Response& res) {
    const json body = json::parse(req.body, nullptr, false);
    if (body.is_discarded()) return send_error(res, gp::ErrorCode::bad_request, "the body is not valid JSON");
    gp::SubmitRequest submit;
    try {
      submit = gp::submit_request_from_json(body);
    } catch (const std::invalid_argument& e) {
      return send_error(res, gp::ErrorCode::bad_request, e.what());
    }
    // Only the file's base name goes into messages: no paths from the client.
    std::string name = submit.plan_name.empty() ? "plan.toml" : submit.plan_name;
    name = name.substr(name.find_last_of('/') == std::string::npos ? 0 : name.find_last_of('/') + 1);
    daemon::Plan plan;
    daemon::ExpandedPlan expanded;
    try {
      plan = daemon::parse_plan(submit.plan_toml, name, rig_);
      expanded = daemon::expand_plan(plan, rig_);
    } catch (const daemon::PlanError& e) {
      return send_error(res, gp::ErrorCode::plan_refused, e.what());
    }
    gp::PlanCheckMessage check;
    check.points = static_cast<std::int64_t>(expanded.points.size());
    check.masked = expanded.masked;
    check.dropped_by_symmetry = expanded.dropped_by_symmetry;
    check.estimated_rig_time = expanded.estimate.total();
    check.motion = expanded.estimate.motion;
    check.settle = expanded.estimate.settle;
    check.integration = expanded.estimate.integration;
    check.references = expanded.estimate.references;
    if (submit.dry_run) return send(res, 200, json{{"dry_run", true}, {"plan", check}});
    const std::int64_t id = engine_.submit(plan, expanded, submit.plan_toml);
    send(res, 201, json{{"id", id}, {"plan", check}, {"run", to_message(*store_.run(id), false)}});
  });
  auto command = [this](const char* verb) {
    return [this, verb](const httplib::Request& req, httplib::Response& res) {
      const auto id = run_id(req);
      if (!id || !store_.run(*id)) return send_error(res, gp::ErrorCode::not_found, "no run " + std::string(req.matches[1]));
      const std::string verb_s = verb;
      const std::string refused = verb_s == "pause"    ? engine_.pause(*id)
                                  : verb_s == "resume" ? engine_.resume(*id)
                                                       : engine_.abort(*id);
      if (!refused.empty()) return send_error(res, gp::ErrorCode::conflict, refused);
      send(res, 202, json{{"id", *id}, {"accepted", verb_s}});
    };
  };
  s.Post(R"(/v1/runs/([^/]+)/pause)", command("pause"));
  s.Post(R"(/v1/runs/([^/]+)/resume)", command("resume"));
  s.Post(R"(/v1/runs/([^/]+)/abort)", command("abort"));
  // Fits of a stored run (daemon/common fit_input.hpp): the body holds the settings that differ
  // from the paper's protocol on the run's rig; the fit runs here on the stored samples.
  auto fit_json = [](const daemon::FitRecord& f) {
    json settings = json::parse(f.settings_json, nullptr, false);
    json result = json::parse(f.result_json, nullptr, false);
    if (result.is_discarded() || !result.is_object()) result = json::object();
    return json{{"id", f.id},
                {"run_id", f.run_id},
                {"created_at", f.created_at},
                {"settings", settings.is_discarded() ? json(nullptr) : settings},
                {"report", result.value("report", json(nullptr))},
                {"input", result.value("input", json(nullptr))},
                {"software_version", result.value("software_version", std::string())}};
  };
  s.Post(R"(/v1/runs/([^/]+)/fits)", [this, fit_json](const httplib::Request& req, httplib::Response& res) {
    const auto id = run_id(req);
    if (!id || !store_.run(*id)) return send_error(res, gp::ErrorCode::not_found, "no run " + std::string(req.matches[1]) + " (gonioctl runs lists them)");
    const json body = req.body.empty() ? json::object() : json::parse(req.body, nullptr, false);
    if (body.is_discarded()) return send_error(res, gp::ErrorCode::bad_request, "the body is not valid JSON (fit settings, e.g. {\"models\":[\"ggx\"]})");
    try {
      const daemon::StoredFit fit = daemon::fit_stored_run(store_, *id, body, gp::kSoftwareVersion);
      send(res, 201, fit_json(fit.record));
    } catch (const std::out_of_range& e) {
      send_error(res, gp::ErrorCode::not_found, e.what());
    } catch (const std::invalid_argument& e) {
      send_error(res, gp::ErrorCode::bad_request, e.what());
    }
  });
  s.Get(R"(/v1/runs/([^/]+)/fits)", [this, fit_json](const httplib::Request& req, httplib::Response& res) {
    const auto id = run_id(req);
    if (!id || !store_.run(*id)) return send_error(res, gp::ErrorCode::not_found, "no run " + std::string(req.matches[1]));
    json list = json::array();
    for (const auto& f : store_.fits(*id)) list.push_back(fit_json(f));
    send(res, 200, json{{"run_id", *id}, {"fits", list}});
  });
  s.Post("/v1/estop", [this](const httplib::Request&, httplib::Response& res) {
    engine_.emergency_stop();
    send(res, 202, json{{"accepted", "estop"}});
  });
  s.Get("/v1/events", [this](const httplib::Request& req, httplib::Response& res) {
    std::int64_t after = 0;
    if (req.has_param("after")) {
      try {
        after = std::stoll(req.get_param_value("after"));
      } catch (...) {
        return send_error(res, gp::ErrorCode::bad_request, "'after' must be an event id");
      }
    }
    res.set_header("Cache-Control", "no-cache");
    res.set_chunked_content_provider("text/event-stream", [this, after](size_t, httplib::DataSink& sink) mutable {
      const auto events = hub_.wait_after(after, 1000);
      if (events.empty()) {
        const std::string ping = ": keep-alive\n\n";  // lets the server notice a gone client
        return sink.write(ping.data(), ping.size());
      }
      for (const auto& e : events) {
        const std::string frame = "id: " + std::to_string(e.id) + "\nevent: " + e.kind +
                                  "\ndata: " + json(e).dump() + "\n\n";
        if (!sink.write(frame.data(), frame.size())) return false;
        after = e.id;
      }
      return true;
    });
  });
}

Api::~Api() = default;

int Api::bind(const std::string& host, int port) {
  if (port == 0) {
    const int bound = server_->bind_to_any_port(host);
    if (bound < 0) throw std::runtime_error("cannot listen on " + host + ": pick another --listen address");
    return bound;
  }
  if (!server_->bind_to_port(host, port))
    throw std::runtime_error("cannot listen on " + host + ":" + std::to_string(port) +
                             " (in use, or not an address of this machine): pick another --listen");
  return port;
}

void Api::serve() { server_->listen_after_bind(); }

void Api::stop() {
  hub_.close();
  server_->stop();
}

}  // namespace gonio::goniod
