#include "api.hpp"

#include <httplib.h>

#include <algorithm>
#include <cctype>
#include <chrono>
#include <cmath>
#include <cstdlib>
#include <regex>
#include <thread>

#include "gonio/daemon/fit_input.hpp"
#include "http_workers.hpp"
#include "gonio/protocol/version.hpp"
#include "run_files.hpp"
#include "web_assets.hpp"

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

// A run as the API shows it; the plan text only where one run is asked for (GET /v1/runs/{id}).
gp::RunMessage to_message(const daemon::RunSummary& r, const std::string& plan_toml = "") {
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
  m.plan_toml = plan_toml;
  return m;
}

// Constant-time comparison: the token's length leaks, its content does not.
bool same_token(const std::string& a, const std::string& b) {
  if (a.size() != b.size()) return false;
  unsigned char diff = 0;
  for (size_t k = 0; k < a.size(); ++k) diff |= static_cast<unsigned char>(a[k] ^ b[k]);
  return diff == 0;
}

// Untrusted text quoted in a message: cut short so an answer stays small.
std::string echo(const std::string& text) {
  constexpr size_t kMax = 64;
  return text.size() > kMax ? text.substr(0, kMax) + "..." : text;
}

// A run id in a path is a positive whole number (18 digits at most: no overflow).
std::optional<std::int64_t> parse_run_id(const std::string& text) {
  if (text.empty() || text.size() > 18) return std::nullopt;
  for (char c : text)
    if (c < '0' || c > '9') return std::nullopt;
  const long long v = std::stoll(text);
  if (v <= 0) return std::nullopt;
  return v;
}

// The run a path names: sends 400 for a malformed id, 404 for one that is not stored.
std::optional<std::int64_t> find_run(const httplib::Request& req, httplib::Response& res, daemon::Store& store) {
  const std::string text = req.matches[1];
  const auto id = parse_run_id(text);
  if (!id) {
    send_error(res, gp::ErrorCode::bad_request,
               "run id '" + echo(text) + "' is not a positive whole number (gonioctl runs lists the ids)");
    return std::nullopt;
  }
  if (!store.run_summary(*id)) {
    send_error(res, gp::ErrorCode::not_found, "no run " + text + " (gonioctl runs lists them)");
    return std::nullopt;
  }
  return id;
}

// A cursor or a count in a query string: digits only (18 at most: no overflow).
std::optional<std::int64_t> whole_number(const std::string& text) {
  if (text.empty() || text.size() > 18 || text.find_first_not_of("0123456789") != std::string::npos)
    return std::nullopt;
  return std::stoll(text);
}

// The lists that come in pages: ?limit=N&after=CURSOR, the answer's `next` the cursor of the
// following page (null on the last). docs/api.md, "Pages".
struct PageSpec {
  const char* rows;            // what a page holds
  const char* cursor;          // what `after` names
  std::size_t default_limit, max_limit;
  std::int64_t from_start;     // `after` when it is not given
};
constexpr PageSpec kRunPages{"runs", "a run id", 100, 1000, 0};
constexpr PageSpec kSamplePages{"samples", "a point index", 1000, 10000, -1};
constexpr PageSpec kEventPages{"events", "an event id", 1000, 10000, 0};

struct PageQuery {
  std::int64_t after = 0;
  std::size_t limit = 0;
};

// The page a request asks for; sends 400 naming the bad parameter and returns nullopt otherwise.
std::optional<PageQuery> page_query(const httplib::Request& req, httplib::Response& res, const PageSpec& spec) {
  PageQuery q{spec.from_start, spec.default_limit};
  if (req.has_param("limit")) {
    const std::string text = req.get_param_value("limit");
    const auto n = whole_number(text);
    if (!n || *n < 1 || static_cast<std::size_t>(*n) > spec.max_limit) {
      send_error(res, gp::ErrorCode::bad_request,
                 "'limit' must be a whole number from 1 to " + std::to_string(spec.max_limit) + " (" + spec.rows +
                     " per page; " + std::to_string(spec.default_limit) + " when not given), not '" + echo(text) + "'");
      return std::nullopt;
    }
    q.limit = static_cast<std::size_t>(*n);
  }
  if (req.has_param("after")) {
    const std::string text = req.get_param_value("after");
    const auto n = whole_number(text);
    if (!n) {
      send_error(res, gp::ErrorCode::bad_request,
                 std::string("'after' must be ") + spec.cursor + " (a whole number >= 0: the previous page's 'next'; " +
                     "leave it out for the first page), not '" + echo(text) + "'");
      return std::nullopt;
    }
    q.after = *n;
  }
  return q;
}

// Rows were read with limit + 1: one more than the page means a next page, whose cursor is the
// last row kept.
template <class Row, class Cursor>
json next_page(std::vector<Row>& rows, std::size_t limit, Cursor cursor_of) {
  if (rows.size() <= limit) return nullptr;
  rows.resize(limit);
  return cursor_of(rows.back());
}

bool blank(const std::string& text) {
  return std::all_of(text.begin(), text.end(), [](char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; });
}

// The body of a command that takes no fields: empty, or {}. Sends 400 and returns false otherwise.
bool no_fields(const httplib::Request& req, httplib::Response& res, const std::string& verb) {
  if (blank(req.body)) return true;
  const json body = json::parse(req.body, nullptr, false);
  std::string why;
  if (body.is_discarded()) why = "the body is not valid JSON";
  else if (!body.is_object()) why = "the body must be a JSON object";
  else if (!body.empty()) why = "unknown field '" + echo(body.begin().key()) + "'";
  if (why.empty()) return true;
  send_error(res, gp::ErrorCode::bad_request, why + ": " + verb + " takes no fields (send no body, or {})");
  return false;
}

// The endpoints, for answers about the wrong method (405) and unknown query parameters.
struct Endpoint {
  std::regex path;
  std::vector<std::string> methods;
  std::vector<std::string> params;
};
const std::vector<Endpoint>& endpoints() {
  static const std::vector<Endpoint> all = {
      {std::regex("/v1/status"), {"GET"}, {}},
      {std::regex("/v1/rig"), {"GET"}, {}},
      {std::regex("/v1/runs"), {"GET", "POST"}, {"limit", "after"}},
      {std::regex("/v1/runs/[^/]+"), {"GET"}, {}},
      {std::regex("/v1/runs/[^/]+/(samples|events)"), {"GET"}, {"limit", "after"}},
      {std::regex("/v1/runs/[^/]+/fits"), {"GET", "POST"}, {}},
      {std::regex("/v1/runs/[^/]+/fits/[^/]+/curve"), {"GET"}, {"model", "step"}},
      {std::regex("/v1/runs/[^/]+/export"), {"GET"}, {"format", "side", "incidence"}},
      {std::regex("/v1/runs/[^/]+/plot"), {"GET"}, {"format", "side", "fit"}},
      {std::regex("/v1/runs/[^/]+/(pause|resume|abort)"), {"POST"}, {}},
      {std::regex("/v1/estop"), {"POST"}, {}},
      {std::regex("/v1/events"), {"GET"}, {"after"}},
      {std::regex("/|/web/.+"), {"GET"}, {}},  // the web page's files (web_assets.hpp)
  };
  return all;
}
const Endpoint* endpoint_of(const std::string& path) {
  for (const auto& e : endpoints())
    if (std::regex_match(path, e.path)) return &e;
  return nullptr;
}

// Why a request path is refused before routing: an encoded slash, backslash or NUL (which would
// let one segment pose as several), or a "." / ".." segment. Empty: the path is fine.
std::string path_trick(const httplib::Request& req) {
  std::string raw = req.target.substr(0, req.target.find('?'));
  std::string lower = raw;
  std::transform(lower.begin(), lower.end(), lower.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  for (const char* bad : {"%2f", "%5c", "%00"})
    if (lower.find(bad) != std::string::npos) return std::string("an encoded '") + (bad[2] == 'f' ? "/" : bad[2] == 'c' ? "\\" : "NUL") + "'";
  if (req.path.find('\\') != std::string::npos) return "a backslash";
  if (req.path.find('\0') != std::string::npos) return "a NUL byte";
  size_t start = 0;
  while (start <= req.path.size()) {
    const size_t end = std::min(req.path.find('/', start), req.path.size());
    const std::string segment = req.path.substr(start, end - start);
    if (segment == "." || segment == "..") return "a '" + segment + "' segment";
    start = end + 1;
  }
  return "";
}

// The media type of a Content-Type header, lower case, without parameters.
std::string media_type(const std::string& header) {
  std::string type = header.substr(0, header.find(';'));
  while (!type.empty() && (type.back() == ' ' || type.back() == '\t')) type.pop_back();
  while (!type.empty() && (type.front() == ' ' || type.front() == '\t')) type.erase(type.begin());
  std::transform(type.begin(), type.end(), type.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return type;
}

// Every answer, the API's and the page's: the page's scripts and styles come from goniod only (no
// inline script or style, no eval), it is never framed, and no type is sniffed.
constexpr const char* kContentSecurityPolicy =
    "default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self'; connect-src 'self'; "
    "object-src 'none'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'";

// A query parameter's value, or `fallback` when it is not given.
std::string param_or(const httplib::Request& req, const char* name, const std::string& fallback) {
  return req.has_param(name) ? req.get_param_value(name) : fallback;
}

// A download (attachment: the browser saves it) or a drawing shown in place (inline), named for
// the browser's save dialog.
void send_file(httplib::Response& res, const RunFile& file, const char* disposition = "attachment") {
  res.status = 200;
  res.set_header("Content-Disposition", std::string(disposition) + "; filename=\"" + file.filename + "\"");
  res.set_content(file.body, file.content_type.c_str());
}

void send_refusal(httplib::Response& res, const RunFileRefusal& e) {
  using K = RunFileRefusal::Kind;
  send_error(res, e.kind() == K::bad_request ? gp::ErrorCode::bad_request
                  : e.kind() == K::not_found ? gp::ErrorCode::not_found
                                             : gp::ErrorCode::conflict,
             e.what());
}

// The answer to an emergency stop: each axis and whether its controller confirmed the stop; an
// axis that did not is named in a 502 error saying to stop it by hand.
void estop_reply(httplib::Response& res, const EstopOutcome& out) {
  json axes = json::array();
  for (const auto& a : out.report.axes) {
    json one{{"axis", a.axis}, {"controller", a.controller}, {"confirmed", a.confirmed}, {"seconds", a.seconds}};
    if (!a.confirmed) {
      one["error"] = a.error;
      one["action"] = "stop " + a.axis + " by hand: its controller's stop input, or its motor power";
    }
    axes.push_back(one);
  }
  json body = out.report.all_confirmed()
                  ? json{{"accepted", "estop"}}
                  : gp::to_json(gp::ErrorMessage{gp::ErrorCode::device_error, "emergency stop " + out.report.summary()});
  body["confirmed"] = out.report.all_confirmed();
  body["axes"] = axes;
  body["run_id"] = out.run_id;
  if (out.run_state) body["run_state"] = daemon::to_string(*out.run_state);
  send(res, out.report.all_confirmed() ? 200 : gp::http_status(gp::ErrorCode::device_error), body);
}

json fit_json(const daemon::FitRecord& f) {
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
}

}  // namespace

Api::Api(const gp::Rig& rig, daemon::Store& store, Scheduler& scheduler, EventHub& hub, Fitter& fitter,
         std::string token, ApiOptions options)
    : rig_(rig), store_(store), scheduler_(scheduler), hub_(hub), fitter_(fitter), token_(std::move(token)),
      options_(options), server_(std::make_unique<httplib::Server>()) {
  add_routes();
}

void Api::add_routes() {
  httplib::Server& s = *server_;
  // A thread for every connection (http_workers.hpp): an estop never waits for a worker.
  s.new_task_queue = [] { return new ElasticTaskQueue(); };
  s.set_payload_max_length(kMaxBody);
  // A browser keeps idle connections open, and goniod's stop waits for every connection's thread,
  // which notices the stop only when its keep-alive wait ends: 1 s instead of httplib's 5 keeps
  // a SIGTERM with a web page open quick (a reconnect on loopback costs nothing).
  s.set_keep_alive_timeout(1);
  s.set_default_headers({{"Content-Security-Policy", kContentSecurityPolicy},
                         {"X-Content-Type-Options", "nosniff"},
                         {"X-Frame-Options", "DENY"},
                         {"Referrer-Policy", "no-referrer"}});
  // The API's answers are never cached (a status is stale at once); the page's files say their own.
  s.set_post_routing_handler([](const httplib::Request&, httplib::Response& res) {
    if (!res.has_header("Cache-Control")) res.set_header("Cache-Control", "no-store");
  });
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
    const int status = res.status;
    if (status == 404)
      send_error(res, gp::ErrorCode::not_found, "no such endpoint: " + req.method + " " + echo(req.path) + " (see docs/api.md)");
    else if (status == 413)
      send_error(res, gp::ErrorCode::too_large, "request body larger than 1 MiB (a plan is a few kB)");
    else if (status == 400)
      send_error(res, gp::ErrorCode::bad_request, "malformed HTTP request (request line, headers or body framing)");
    else {
      // Anything else the HTTP layer refuses (414 URI too long, ...): JSON too, with its status.
      send_error(res, status >= 500 ? gp::ErrorCode::internal : gp::ErrorCode::bad_request,
                 "the HTTP layer refused the request (HTTP " + std::to_string(status) + ")");
      res.status = status;
    }
  });
  // Before routing, in this order: path tricks; the token for anything but a read; the method
  // and query parameters of the endpoint; the body's framing and media type.
  s.set_pre_routing_handler([this](const httplib::Request& req, httplib::Response& res) {
    using R = httplib::Server::HandlerResponse;
    if (const std::string trick = path_trick(req); !trick.empty()) {
      send_error(res, gp::ErrorCode::bad_request,
                 "the path " + echo(req.target.substr(0, req.target.find('?'))) + " contains " + trick +
                     ": paths are plain /v1/... (see docs/api.md)");
      return R::Handled;
    }
    const bool read = req.method == "GET" || req.method == "HEAD";
    const bool estop = req.method == "POST" && req.path == "/v1/estop";
    // [api] estop_needs_token = false: a stop anyone who reaches goniod may press (docs/safety.md).
    if (!read && !(estop && !rig_.api.estop_needs_token)) {
      const std::string header = req.get_header_value("Authorization");
      const std::string prefix = "Bearer ";
      if (header.rfind(prefix, 0) != 0 || !same_token(header.substr(prefix.size()), token_)) {
        send_error(res, gp::ErrorCode::unauthorized,
                   "missing or wrong bearer token: send 'Authorization: Bearer <token>' with the "
                   "contents of goniod's token file");
        return R::Handled;
      }
    }
    const bool chunked = req.get_header_value("Transfer-Encoding").find("chunked") != std::string::npos;
    if (estop) {
      // At once, with whatever body or none (curl -d sends a form, a panic button may send
      // anything): the body is not even read. Then the connection cannot carry another request.
      estop_reply(res, scheduler_.emergency_stop());
      const std::string length = req.get_header_value("Content-Length");
      if (chunked || (!length.empty() && length != "0")) res.set_header("Connection", "close");
      return R::Handled;
    }
    if (!read && !chunked && !req.has_header("Content-Length")) {
      // RFC 9112 6.3: a request with neither Content-Length nor Transfer-Encoding has no body
      // (curl -X POST without -d). httplib 0.11 would read to end of stream instead and answer a
      // bare 400 after its read timeout, so the empty body is made explicit. The Request is
      // httplib's own non-const object; only the handler's view of it is const.
      const_cast<httplib::Request&>(req).headers.emplace("Content-Length", "0");
    }
    const Endpoint* endpoint = endpoint_of(req.path);
    if (!endpoint) return R::Unhandled;  // 404 from the router
    const std::string method = req.method == "HEAD" ? "GET" : req.method;
    if (std::find(endpoint->methods.begin(), endpoint->methods.end(), method) == endpoint->methods.end()) {
      std::string allow;
      for (const auto& m : endpoint->methods) allow += (allow.empty() ? "" : ", ") + m;
      send_error(res, gp::ErrorCode::method_not_allowed,
                 req.method + " is not allowed on " + echo(req.path) + " (allowed: " + allow + ")");
      res.set_header("Allow", allow);
      return R::Handled;
    }
    for (const auto& [key, value] : req.params)
      if (std::find(endpoint->params.begin(), endpoint->params.end(), key) == endpoint->params.end()) {
        std::string takes;
        for (const auto& p : endpoint->params) takes += (takes.empty() ? "" : ", ") + p;
        send_error(res, gp::ErrorCode::bad_request,
                   "unknown query parameter '" + echo(key) + "' for " + method + " " + echo(req.path) +
                       (takes.empty() ? " (it takes none)" : " (it takes: " + takes + ")"));
        return R::Handled;
      }
    if (read) return R::Unhandled;
    const std::string length = req.get_header_value("Content-Length");
    if ((chunked || (!length.empty() && length != "0")) &&
        media_type(req.get_header_value("Content-Type")) != "application/json") {
      const std::string type = req.get_header_value("Content-Type");
      send_error(res, gp::ErrorCode::unsupported_media_type,
                 "the body must be JSON sent as 'Content-Type: application/json', not " +
                     (type.empty() ? std::string("without a Content-Type") : "'" + echo(type) + "'"));
      return R::Handled;
    }
    return R::Unhandled;
  });

  s.Get("/v1/status", [this](const httplib::Request&, httplib::Response& res) {
    const RigStatus st = scheduler_.status();
    gp::StatusMessage m;
    m.software_version = gp::kSoftwareVersion;
    m.rig = rig_.name;
    m.state = to_string(st.activity);
    m.run_id = st.run_id;
    m.points_done = st.progress.points_done;
    m.points_total = st.progress.points_total;
    m.rig_time = st.progress.rig_time;
    m.estimated_left = st.progress.estimated_left;
    m.last_bsdf = st.progress.last_bsdf;
    m.last_point = st.progress.last_point;
    m.reason = st.reason;
    m.estopped = st.estopped;
    json body = m;
    // Where a live client starts following: GET /v1/events?after=last_event_id sends what happens next.
    body["last_event_id"] = store_.last_event_id();
    send(res, 200, body);
  });
  s.Get("/v1/rig", [this](const httplib::Request&, httplib::Response& res) { send(res, 200, gp::to_json(rig_)); });
  // Lists come in pages (PageSpec); the store reads one row more than the page to know whether
  // another follows. Reads go through the store's read connections: they never wait for a commit.
  s.Get("/v1/runs", [this](const httplib::Request& req, httplib::Response& res) {
    const auto page = page_query(req, res, kRunPages);
    if (!page) return;
    auto runs = store_.runs(page->after, page->limit + 1);
    const json next = next_page(runs, page->limit, [](const daemon::RunSummary& r) { return r.id; });
    json list = json::array();
    for (const auto& r : runs) list.push_back(to_message(r));
    send(res, 200, json{{"runs", list}, {"next", next}});
  });
  s.Get(R"(/v1/runs/([^/]+))", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = find_run(req, res, store_);
    if (!id) return;
    const auto run = store_.run(*id);
    send(res, 200, to_message(*run, run->plan_toml));
  });
  s.Get(R"(/v1/runs/([^/]+)/samples)", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = find_run(req, res, store_);
    if (!id) return;
    const auto page = page_query(req, res, kSamplePages);
    if (!page) return;
    auto samples = store_.samples(*id, page->after, page->limit + 1);
    const json next = next_page(samples, page->limit, [](const daemon::SampleRecord& x) { return x.point_index; });
    // The geometry of this page's points only.
    std::vector<daemon::PlannedPoint> points;
    if (!samples.empty()) points = store_.planned_points(*id, samples.front().point_index, samples.back().point_index);
    std::size_t at = 0;
    json list = json::array();
    for (const auto& x : samples) {
      gp::SampleMessage m;
      m.run_id = x.run_id;
      m.point = x.point_index;
      while (at < points.size() && points[at].index < x.point_index) ++at;
      if (at < points.size() && points[at].index == x.point_index) {
        const auto& p = points[at];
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
    send(res, 200, json{{"run_id", *id}, {"samples", list}, {"next", next}});
  });
  s.Get(R"(/v1/runs/([^/]+)/events)", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = find_run(req, res, store_);
    if (!id) return;
    const auto page = page_query(req, res, kEventPages);
    if (!page) return;
    auto events = store_.events(*id, page->after, page->limit + 1);
    const json next = next_page(events, page->limit, [](const daemon::EventRecord& e) { return e.id; });
    json list = json::array();
    for (const auto& e : events) list.push_back(to_message(e));
    send(res, 200, json{{"run_id", *id}, {"events", list}, {"next", next}});
  });
  s.Post("/v1/runs", [this](const httplib::Request& req, httplib::Response& res) {
    if (blank(req.body))
      return send_error(res, gp::ErrorCode::bad_request, "the body is empty: send {\"plan_toml\": the plan file's text}");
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
      daemon::EstimateOptions estimate;
      estimate.poll_period = scheduler_.poll_period();  // the poll lag goniod will really have
      expanded = daemon::expand_plan(plan, rig_, estimate);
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
    const std::int64_t id = scheduler_.submit(plan, expanded, submit.plan_toml);
    send(res, 201, json{{"id", id}, {"plan", check}, {"run", to_message(*store_.run(id))}});
  });
  auto command = [this](const char* verb) {
    return [this, verb](const httplib::Request& req, httplib::Response& res) {
      const std::string verb_s = verb;
      if (!no_fields(req, res, verb_s)) return;
      const auto id = find_run(req, res, store_);
      if (!id) return;
      const CommandResult r = verb_s == "pause"    ? scheduler_.pause(*id)
                              : verb_s == "resume" ? scheduler_.resume(*id)
                                                   : scheduler_.abort(*id);
      if (r.not_found) return send_error(res, gp::ErrorCode::not_found, r.message + " (gonioctl runs lists them)");
      if (!r.accepted) {
        // The refusal names the state found, in the message and as a field.
        json body = gp::to_json(gp::ErrorMessage{gp::ErrorCode::conflict, r.message});
        if (r.found) body["error"]["state"] = daemon::to_string(*r.found);
        return send(res, gp::http_status(gp::ErrorCode::conflict), body);
      }
      json body{{"id", *id}, {"accepted", verb_s}};
      if (r.found) body["was"] = daemon::to_string(*r.found);
      send(res, 202, body);
    };
  };
  s.Post(R"(/v1/runs/([^/]+)/pause)", command("pause"));
  s.Post(R"(/v1/runs/([^/]+)/resume)", command("resume"));
  s.Post(R"(/v1/runs/([^/]+)/abort)", command("abort"));
  // Fits of a stored run (daemon/files fit_input.hpp): the body holds the settings that differ
  // from the paper's protocol on the run's rig. The settings are checked here; the fit runs on
  // the fitter's thread while this handler waits up to options_.fit_wait (gonioctl fit wants the answer),
  // then answers 202 with the job: GET /v1/runs/{id}/fits lists the fit when it is done.
  s.Post(R"(/v1/runs/([^/]+)/fits)", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = find_run(req, res, store_);
    if (!id) return;
    const json body = blank(req.body) ? json::object() : json::parse(req.body, nullptr, false);
    if (body.is_discarded()) return send_error(res, gp::ErrorCode::bad_request, "the body is not valid JSON (fit settings, e.g. {\"models\":[\"ggx\"]})");
    try {
      const auto run = store_.run(*id);
      const gp::Rig snapshot = gp::parse_rig(run->rig_toml, "run " + std::to_string(*id) + " rig snapshot");
      (void)daemon::fit_settings_from_json(body, daemon::paper_fit_settings(snapshot));
    } catch (const std::invalid_argument& e) {
      return send_error(res, gp::ErrorCode::bad_request, e.what());
    } catch (const gp::RigError& e) {
      return send_error(res, gp::ErrorCode::internal, std::string("the run's rig snapshot does not parse: ") + e.what());
    }
    const auto job = fitter_.submit(*id, body);
    if (!job) return send_error(res, gp::ErrorCode::conflict, "the fitter's queue is full: wait for the queued fits (GET /v1/runs/" + std::to_string(*id) + "/fits) and try again");
    // At most max_fit_waits requests wait for their fit at once; the others answer 202 at once.
    std::optional<Fitter::Outcome> outcome;
    if (fit_waits_.fetch_add(1) < options_.max_fit_waits) outcome = fitter_.wait(*job, options_.fit_wait);
    fit_waits_.fetch_sub(1);
    if (!outcome)
      return send(res, 202, json{{"job", *job}, {"run_id", *id}, {"state", "queued"},
                                 {"wait", "GET /v1/runs/" + std::to_string(*id) + "/fits lists the fit when it is done; the event stream shows a 'fit' event"}});
    using Outcome = Fitter::Outcome;
    switch (outcome->status) {
      case Outcome::Status::done: return send(res, 201, fit_json(outcome->record));
      case Outcome::Status::not_found: return send_error(res, gp::ErrorCode::not_found, outcome->error);
      case Outcome::Status::bad_request: return send_error(res, gp::ErrorCode::bad_request, outcome->error);
      case Outcome::Status::failed: return send_error(res, gp::ErrorCode::internal, outcome->error);
    }
  });
  s.Get(R"(/v1/runs/([^/]+)/fits)", [this](const httplib::Request& req, httplib::Response& res) {
    const auto id = find_run(req, res, store_);
    if (!id) return;
    json list = json::array();
    for (const auto& f : store_.fits(*id)) list.push_back(fit_json(f));
    send(res, 200, json{{"run_id", *id}, {"fits", list}});
  });
  // Downloads and drawings of a stored run (run_files.hpp): the exports and plot gonioctl writes,
  // and a fit's predicted curve evaluated by analysis, for the web page and for scripts alike.
  auto run_file = [this](const httplib::Request& req, httplib::Response& res, auto&& make) {
    const auto id = find_run(req, res, store_);
    if (!id) return;
    try {
      make(*id);
    } catch (const RunFileRefusal& e) {
      send_refusal(res, e);
    } catch (const std::invalid_argument& e) {  // svg_to_png in a build without cairo
      send_error(res, gp::ErrorCode::internal, e.what());
    }
  };
  s.Get(R"(/v1/runs/([^/]+)/export)", [this, run_file](const httplib::Request& req, httplib::Response& res) {
    run_file(req, res, [&](std::int64_t id) {
      ExportQuery q;
      q.format = param_or(req, "format", q.format);
      q.side = param_or(req, "side", "");
      if (req.has_param("incidence")) {
        const std::string text = req.get_param_value("incidence");
        char* end = nullptr;
        const double v = std::strtod(text.c_str(), &end);
        if (text.empty() || *end != '\0' || !std::isfinite(v) || v < -90 || v > 90)
          throw RunFileRefusal(RunFileRefusal::Kind::bad_request,
                               "'incidence' must be theta_i in degrees, -90 to 90 (e.g. 30), not '" + echo(text) + "'");
        q.incidence = v;
      }
      send_file(res, export_run(store_, id, q));
    });
  });
  s.Get(R"(/v1/runs/([^/]+)/plot)", [this, run_file](const httplib::Request& req, httplib::Response& res) {
    run_file(req, res, [&](std::int64_t id) {
      PlotQuery q;
      q.format = param_or(req, "format", q.format);
      q.side = param_or(req, "side", q.side);
      q.fit = param_or(req, "fit", q.fit);
      send_file(res, plot_run(store_, id, q), "inline");
    });
  });
  s.Get(R"(/v1/runs/([^/]+)/fits/([^/]+)/curve)", [this, run_file](const httplib::Request& req, httplib::Response& res) {
    run_file(req, res, [&](std::int64_t id) {
      const std::string fit_text = req.matches[2];
      const auto fit_id = parse_run_id(fit_text);
      if (!fit_id)
        throw RunFileRefusal(RunFileRefusal::Kind::bad_request,
                             "fit id '" + echo(fit_text) + "' is not a positive whole number (GET /v1/runs/" +
                                 std::to_string(id) + "/fits lists them)");
      CurveQuery q;
      q.model = param_or(req, "model", "");
      if (req.has_param("step")) {
        const std::string text = req.get_param_value("step");
        char* end = nullptr;
        q.step = std::strtod(text.c_str(), &end);
        if (text.empty() || *end != '\0' || !std::isfinite(q.step))
          throw RunFileRefusal(RunFileRefusal::Kind::bad_request,
                               "'step' must be a number of degrees, 0.05 to 10 (default 0.5), not '" + echo(text) + "'");
      }
      send(res, 200, fit_curve(store_, id, *fit_id, q));
    });
  });
  // The web page (docs/web.md): files compiled into goniod, revalidated by ETag on every load
  // (no-cache), so a new goniod's page is never mixed with an old one's scripts.
  s.Get(R"(/|/web/.+)", [](const httplib::Request& req, httplib::Response& res) {
    for (const web::Asset& a : web::assets()) {
      if (a.path != req.path) continue;
      res.set_header("Cache-Control", "no-cache");
      res.set_header("ETag", std::string(a.etag));
      if (req.get_header_value("If-None-Match") == a.etag) {
        res.status = 304;
        return;
      }
      res.status = 200;
      res.set_content(std::string(a.body), std::string(a.content_type).c_str());
      return;
    }
    send_error(res, gp::ErrorCode::not_found, "no such file: " + echo(req.path) + " (the page is at /)");
  });
  s.Post("/v1/estop", [this](const httplib::Request&, httplib::Response& res) {
    // Taken in the pre-routing handler, before the body is read; this route only keeps the
    // endpoint in httplib's table.
    estop_reply(res, scheduler_.emergency_stop());
  });
  // Server-sent events: every event after `after` (or the Last-Event-ID a reconnecting
  // EventSource sends), from the store while they are older than the live buffer, then live.
  s.Get("/v1/events", [this](const httplib::Request& req, httplib::Response& res) {
    std::int64_t after = 0;
    for (const auto& [name, text] : {std::pair<std::string, std::string>{"after", req.get_param_value("after")},
                                     {"Last-Event-ID", req.get_header_value("Last-Event-ID")}}) {
      if (text.empty()) continue;
      const auto id = text == "0" ? std::optional<std::int64_t>(0) : parse_run_id(text);
      if (!id)
        return send_error(res, gp::ErrorCode::bad_request,
                          "'" + name + "' must be an event id (a whole number >= 0), not '" + echo(text) + "'");
      after = std::max(after, *id);  // a reconnect's Last-Event-ID is past the first URL's after
    }
    if (streams_.fetch_add(1) >= options_.max_streams) {
      streams_.fetch_sub(1);
      res.set_header("Retry-After", "5");
      return send_error(res, gp::ErrorCode::unavailable,
                        std::to_string(options_.max_streams) +
                            " live event streams are open already (each gonioctl --follow and each open web page "
                            "holds one): close one, or read GET /v1/runs/{id}/events instead");
    }
    res.set_header("Cache-Control", "no-cache");
    struct Follow {
      std::int64_t last_id = 0;             // every stored event up to this id was sent
      std::optional<std::uint64_t> seq;     // the live buffer's position, once caught up
      bool started = false;
    };
    auto follow = std::make_shared<Follow>();
    follow->last_id = after;
    res.set_chunked_content_provider(
        "text/event-stream",
        [this, follow](size_t, httplib::DataSink& sink) {
          auto write = [&](const std::string& text) { return sink.write(text.data(), text.size()); };
          auto frame = [&](const gp::EventMessage& e) {
            std::string out;
            if (e.id != 0) out += "id: " + std::to_string(e.id) + "\n";  // unstored events carry none
            out += "event: " + e.kind + "\ndata: " + json(e).dump() + "\n\n";
            return write(out);
          };
          if (!follow->started) {
            follow->started = true;
            if (!write("retry: 1000\n\n")) return false;  // EventSource's reconnect delay
          }
          if (!follow->seq) {
            follow->seq = hub_.locate(follow->last_id);
            if (!follow->seq) {
              // Older than the live buffer (or from before goniod started): from the store.
              constexpr std::size_t kPage = 256;
              const auto older = store_.events_after(follow->last_id, kPage);
              for (const auto& e : older) {
                if (!frame(to_message(e))) return false;
                follow->last_id = e.id;
              }
              return true;  // next call: more from the store, or the buffer takes over
            }
          }
          const auto batch = hub_.wait_after(*follow->seq, 1000);
          if (batch.overrun) {  // this client fell behind the buffer: catch up from the store
            follow->seq.reset();
            return true;
          }
          if (batch.entries.empty()) {
            if (batch.closed) {
              sink.done();
              return true;
            }
            return write(": keep-alive\n\n");  // lets the server notice a gone client
          }
          for (const auto& entry : batch.entries) {
            follow->seq = entry.seq;
            if (entry.event.id != 0 && entry.event.id <= follow->last_id) continue;  // sent from the store
            if (!frame(entry.event)) return false;
            if (entry.event.id != 0) follow->last_id = entry.event.id;
          }
          return true;
        },
        [this](bool) { streams_.fetch_sub(1); });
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

void Api::serve() {
  server_->listen_after_bind();
  served_ = true;
}

void Api::stop() {
  hub_.close();
  // A stop that arrives between bind and serve (a SIGTERM right after the ready line) would be
  // lost: httplib's stop() does nothing until the server runs. Wait for it to run (briefly).
  const auto give_up = std::chrono::steady_clock::now() + std::chrono::seconds(5);
  while (!server_->is_running() && !served_ && std::chrono::steady_clock::now() < give_up)
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  server_->stop();
}

}  // namespace gonio::goniod
