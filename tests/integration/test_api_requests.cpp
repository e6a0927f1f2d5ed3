// Malformed API requests against a running goniod (issue 7, "Bad input"): a table of requests
// written byte for byte on a socket (bad JSON, wrong types, missing and unknown fields, a body
// over 1 MiB, empty bodies, wrong content types, bad run ids, path tricks, unknown paths and
// methods, bad query strings). Each must get its 4xx with {"error":{"code","message"}} whose
// message names what is wrong; afterwards goniod still serves and nothing moved or was stored.
// Then the commands that take no body work without one (curl -X POST without -d).
#include <arpa/inet.h>
#include <gtest/gtest.h>
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <chrono>
#include <string>
#include <thread>
#include <vector>

#include "e2e.hpp"

namespace gonio::test {
namespace {

using nlohmann::json;

struct RawReply {
  int status = 0;
  std::string headers;  // lower case
  std::string body;
};

int port_of(const SimulatedRig& rig) { return std::stoi(rig.url().substr(rig.url().rfind(':') + 1)); }

// One request on a fresh connection, written as given.
RawReply raw_request(const SimulatedRig& rig, const std::string& request) {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw std::runtime_error("socket failed");
  sockaddr_in address{};
  address.sin_family = AF_INET;
  address.sin_port = htons(static_cast<std::uint16_t>(port_of(rig)));
  address.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  timeval timeout{20, 0};  // a reply never takes this long; a hang fails the test instead of blocking it
  ::setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &timeout, sizeof timeout);
  if (::connect(fd, reinterpret_cast<sockaddr*>(&address), sizeof address) != 0) {
    ::close(fd);
    throw std::runtime_error("cannot connect to goniod");
  }
  size_t sent = 0;
  while (sent < request.size()) {
    const ssize_t n = ::send(fd, request.data() + sent, request.size() - sent, MSG_NOSIGNAL);
    if (n <= 0) break;  // goniod may answer (413, 401) and close before it has read everything
    sent += static_cast<size_t>(n);
  }
  // Until the answer is complete (its Content-Length) or goniod closes: after a request it cannot
  // parse, httplib answers at once but keeps the connection until its read timeout.
  std::string text;
  char buffer[4096];
  for (;;) {
    const size_t head = text.find("\r\n\r\n");
    if (head != std::string::npos) {
      std::string lower = text.substr(0, head);
      for (auto& ch : lower) ch = static_cast<char>(std::tolower(static_cast<unsigned char>(ch)));
      const size_t at = lower.find("content-length: ");
      if (at != std::string::npos && text.size() >= head + 4 + std::stoul(lower.substr(at + 16))) break;
    }
    const ssize_t n = ::recv(fd, buffer, sizeof buffer, 0);
    if (n <= 0) break;
    text.append(buffer, static_cast<size_t>(n));
  }
  ::close(fd);
  RawReply reply;
  const size_t end = text.find("\r\n\r\n");
  if (text.rfind("HTTP/1.", 0) != 0 || end == std::string::npos) return reply;
  reply.status = std::stoi(text.substr(9, 3));
  reply.headers = text.substr(0, end);
  for (auto& c : reply.headers) c = static_cast<char>(std::tolower(static_cast<unsigned char>(c)));
  reply.body = text.substr(end + 4);
  return reply;
}

struct Case {
  std::string name;
  std::string method, path;
  std::string body;
  std::string content_type = "application/json";  // "" : no Content-Type header
  bool token = true;
  bool content_length = true;  // false: neither Content-Length nor a body
  int status;
  std::string code;
  std::string message_has;  // the message names what is wrong
};

std::string request_text(const SimulatedRig& rig, const Case& c) {
  std::string r = c.method + " " + c.path + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n";
  if (c.token) r += "Authorization: Bearer " + rig.token() + "\r\n";
  if (!c.content_type.empty()) r += "Content-Type: " + c.content_type + "\r\n";
  if (c.content_length) r += "Content-Length: " + std::to_string(c.body.size()) + "\r\n";
  return r + "\r\n" + c.body;
}

std::vector<Case> malformed(const std::string& plan) {
  const std::string huge = json{{"plan_toml", std::string((1u << 20) + 16, '#')}}.dump();
  const json good{{"plan_toml", plan}, {"dry_run", true}};
  return {
      // POST /v1/runs: the body.
      {"bad JSON", "POST", "/v1/runs", "{\"plan_toml\": ", "application/json", true, true, 400, "bad_request", "not valid JSON"},
      {"JSON not an object", "POST", "/v1/runs", "[1,2]", "application/json", true, true, 400, "bad_request", "must be a JSON object"},
      {"plan_toml a number", "POST", "/v1/runs", R"({"plan_toml": 5})", "application/json", true, true, 400, "bad_request", "'plan_toml' must be a string"},
      {"dry_run a string", "POST", "/v1/runs", json{{"plan_toml", plan}, {"dry_run", "yes"}}.dump(), "application/json", true, true, 400, "bad_request", "'dry_run' must be true or false"},
      {"plan_name an array", "POST", "/v1/runs", json{{"plan_toml", plan}, {"plan_name", json::array()}}.dump(), "application/json", true, true, 400, "bad_request", "'plan_name' must be a string"},
      {"missing plan_toml", "POST", "/v1/runs", "{}", "application/json", true, true, 400, "bad_request", "missing field 'plan_toml'"},
      {"unknown field", "POST", "/v1/runs", json{{"plan_toml", plan}, {"colour", 1}}.dump(), "application/json", true, true, 400, "bad_request", "unknown field 'colour'"},
      {"empty body", "POST", "/v1/runs", "", "application/json", true, true, 400, "bad_request", "the body is empty"},
      {"no body at all", "POST", "/v1/runs", "", "", true, false, 400, "bad_request", "the body is empty"},
      {"body over 1 MiB", "POST", "/v1/runs", huge, "application/json", true, true, 413, "too_large", "larger than 1 MiB"},
      {"text/plain body", "POST", "/v1/runs", good.dump(), "text/plain", true, true, 415, "unsupported_media_type", "not 'text/plain'"},
      {"form body (curl -d default)", "POST", "/v1/runs", good.dump(), "application/x-www-form-urlencoded", true, true, 415, "unsupported_media_type", "application/json"},
      {"body without Content-Type", "POST", "/v1/runs", good.dump(), "", true, true, 415, "unsupported_media_type", "without a Content-Type"},
      {"plan not TOML", "POST", "/v1/runs", R"({"plan_toml": "[plan\nname = "})", "application/json", true, true, 422, "plan_refused", "plan.toml:"},
      // Commands take no fields.
      {"pause with a field", "POST", "/v1/runs/1/pause", R"({"force": true})", "application/json", true, true, 400, "bad_request", "unknown field 'force'"},
      {"resume with bad JSON", "POST", "/v1/runs/1/resume", "resume!", "application/json", true, true, 400, "bad_request", "not valid JSON"},
      {"abort with an array", "POST", "/v1/runs/1/abort", "[]", "application/json", true, true, 400, "bad_request", "must be a JSON object"},
      {"fit settings not JSON", "POST", "/v1/runs/1/fits", "{models", "application/json", true, true, 404, "not_found", "no run 1"},
      // Run ids.
      {"run id not a number", "GET", "/v1/runs/abc", "", "", false, false, 400, "bad_request", "run id 'abc' is not a positive whole number"},
      {"run id negative", "GET", "/v1/runs/-1/samples", "", "", false, false, 400, "bad_request", "run id '-1'"},
      {"run id zero", "GET", "/v1/runs/0/events", "", "", false, false, 400, "bad_request", "run id '0'"},
      {"run id huge", "GET", "/v1/runs/99999999999999999999999", "", "", false, false, 400, "bad_request", "run id '99999999999999999999999'"},
      {"run id with a sign", "POST", "/v1/runs/+1/pause", "", "", true, false, 400, "bad_request", "run id '+1'"},
      {"run id 1e3", "GET", "/v1/runs/1e3/fits", "", "", false, false, 400, "bad_request", "run id '1e3'"},
      {"no such run", "GET", "/v1/runs/99", "", "", false, false, 404, "not_found", "no run 99"},
      {"no such run to abort", "POST", "/v1/runs/99/abort", "", "", true, false, 404, "not_found", "no run 99"},
      // Path tricks.
      {"dot-dot segment", "GET", "/v1/runs/../status", "", "", false, false, 400, "bad_request", "'..' segment"},
      {"encoded dot-dot", "GET", "/v1/runs/%2e%2e/samples", "", "", false, false, 400, "bad_request", "'..' segment"},
      {"encoded slash", "GET", "/v1/runs/1%2Fsamples", "", "", false, false, 400, "bad_request", "encoded '/'"},
      {"encoded slash to a command", "POST", "/v1/runs/1%2fpause", "", "", true, false, 400, "bad_request", "encoded '/'"},
      {"encoded backslash", "GET", "/v1/runs/1%5c..%5csamples", "", "", false, false, 400, "bad_request", "encoded '\\'"},
      {"dot segment", "GET", "/v1/./status", "", "", false, false, 400, "bad_request", "'.' segment"},
      {"encoded NUL", "GET", "/v1/status%00", "", "", false, false, 400, "bad_request", "encoded 'NUL'"},
      // Unknown paths and methods.
      {"unknown path", "GET", "/v1/nothing", "", "", false, false, 404, "not_found", "no such endpoint: GET /v1/nothing"},
      {"unknown version", "GET", "/v2/status", "", "", false, false, 404, "not_found", "no such endpoint"},
      // "/" is the web page since issue 14 (tests/web); the page's folder itself is no endpoint.
      {"the page's folder", "GET", "/web", "", "", false, false, 404, "not_found", "no such endpoint: GET /web"},
      {"unknown POST path", "POST", "/v1/runs/1/restart", "", "", true, false, 404, "not_found", "POST /v1/runs/1/restart"},
      {"DELETE a run", "DELETE", "/v1/runs/1", "", "", true, false, 405, "method_not_allowed", "DELETE is not allowed on /v1/runs/1 (allowed: GET)"},
      {"PUT the status", "PUT", "/v1/status", "{}", "application/json", true, true, 405, "method_not_allowed", "PUT is not allowed"},
      {"PATCH the runs", "PATCH", "/v1/runs", "{}", "application/json", true, true, 405, "method_not_allowed", "allowed: GET, POST"},
      {"GET the estop", "GET", "/v1/estop", "", "", false, false, 405, "method_not_allowed", "GET is not allowed on /v1/estop"},
      {"GET a command", "GET", "/v1/runs/1/pause", "", "", false, false, 405, "method_not_allowed", "allowed: POST"},
      {"POST the status", "POST", "/v1/status", "", "", true, false, 405, "method_not_allowed", "POST is not allowed"},
      {"made-up method", "BREW", "/v1/status", "", "", false, false, 400, "bad_request", "malformed HTTP request"},
      // Query strings.
      {"after not a number", "GET", "/v1/events?after=abc", "", "", false, false, 400, "bad_request", "'after' must be an event id"},
      {"after negative", "GET", "/v1/events?after=-5", "", "", false, false, 400, "bad_request", "not '-5'"},
      {"after with trailing text", "GET", "/v1/events?after=12abc", "", "", false, false, 400, "bad_request", "not '12abc'"},
      {"unknown parameter", "GET", "/v1/status?verbose=1", "", "", false, false, 400, "bad_request", "unknown query parameter 'verbose'"},
      {"unknown parameter on events", "GET", "/v1/events?after=0&since=3", "", "", false, false, 400, "bad_request", "unknown query parameter 'since'"},
  };
}

TEST(ApiRequests, MalformedRequestsGetA4xxWithAMessageAndChangeNothing) {
  SimulatedRig rig;
  const auto cases = malformed(plan_text("quick-normal.toml"));
  double slowest = 0;
  std::string slowest_case;
  for (const Case& c : cases) {
    SCOPED_TRACE(c.name + ": " + c.method + " " + c.path);
    const auto began = std::chrono::steady_clock::now();
    const RawReply reply = raw_request(rig, request_text(rig, c));
    const double took = std::chrono::duration<double>(std::chrono::steady_clock::now() - began).count();
    if (took > slowest) {
      slowest = took;
      slowest_case = c.name;
    }
    EXPECT_EQ(reply.status, c.status) << reply.body;
    EXPECT_NE(reply.headers.find("content-type: application/json"), std::string::npos) << reply.headers;
    const json body = json::parse(reply.body, nullptr, false);
    ASSERT_TRUE(body.is_object() && body.contains("error") && body["error"].is_object()) << reply.body;
    EXPECT_EQ(body["error"].value("code", ""), c.code) << reply.body;
    const std::string message = body["error"].value("message", "");
    EXPECT_NE(message.find(c.message_has), std::string::npos) << "message: " << message;
    if (c.status == 405) {
      EXPECT_NE(reply.headers.find("allow: "), std::string::npos) << reply.headers;
    }
  }
  RecordProperty("cases", static_cast<int>(cases.size()));
  // Still serving, nothing created, nothing commanded.
  auto [status, body] = rig.get("/v1/status");
  EXPECT_EQ(status, 200) << body.dump();
  EXPECT_EQ(body.value("state", ""), "idle") << body.dump();
  auto [runs_status, runs] = rig.get("/v1/runs");
  ASSERT_EQ(runs_status, 200);
  EXPECT_TRUE(runs.at("runs").empty()) << runs.dump();
  EXPECT_TRUE(read_command_log(rig.command_log()).empty()) << "the simulator was commanded";
  std::printf("%zu malformed requests refused; goniod still serves; slowest answer %.3f s (%s)\n", cases.size(),
              slowest, slowest_case.c_str());
}

// curl -X POST without -d sends neither Content-Length nor a body: the commands that take no
// body must still work, and answer JSON.
TEST(ApiRequests, CommandsWorkWithoutABody) {
  SimulatedRig rig;
  const std::int64_t run = submit(rig, plan_text("paper.toml"), "paper.toml");
  ASSERT_GT(run, 0);
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  while (samples(rig, run).empty()) {
    ASSERT_LT(std::chrono::steady_clock::now(), deadline) << "no sample stored";
    std::this_thread::sleep_for(std::chrono::milliseconds(10));
  }
  auto bodiless = [&](const std::string& path) {
    Case c{"no body", "POST", path, "", "", true, false, 0, "", ""};
    return raw_request(rig, request_text(rig, c));
  };
  const std::string base = "/v1/runs/" + std::to_string(run);
  RawReply pause = bodiless(base + "/pause");
  EXPECT_EQ(pause.status, 202) << pause.body;
  EXPECT_EQ(json::parse(pause.body, nullptr, false).value("accepted", ""), "pause") << pause.body;
  rig.wait_for_run_state(run, {"paused"}, 30);
  RawReply again = bodiless(base + "/pause");
  EXPECT_EQ(again.status, 409) << again.body;
  EXPECT_EQ(json::parse(again.body, nullptr, false)["error"].value("code", ""), "conflict") << again.body;
  RawReply resume = bodiless(base + "/resume");
  EXPECT_EQ(resume.status, 202) << resume.body;
  rig.wait_for_run_state(run, {"running"}, 30);
  RawReply abort = bodiless(base + "/abort");
  EXPECT_EQ(abort.status, 202) << abort.body;
  rig.wait_for_run_state(run, {"aborted"}, 30);
  RawReply estop = bodiless("/v1/estop");
  EXPECT_EQ(estop.status, 200) << estop.body;  // done, and every controller confirmed it
  EXPECT_EQ(json::parse(estop.body, nullptr, false).value("accepted", ""), "estop") << estop.body;
  EXPECT_TRUE(json::parse(estop.body, nullptr, false).value("confirmed", false)) << estop.body;
  EXPECT_TRUE(rig.get("/v1/status").second.value("estopped", false));
  // `{}` is accepted too (what gonioctl sends).
  auto [st, reply] = rig.post("/v1/estop", json::object());
  EXPECT_EQ(st, 200) << reply.dump();
}

}  // namespace
}  // namespace gonio::test
