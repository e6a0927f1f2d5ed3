#include "api_client.hpp"

#include <httplib.h>

#include <cstdlib>
#include <fstream>
#include <sstream>

namespace gonio::cli {

namespace {

constexpr const char* kDefaultUrl = "http://127.0.0.1:8750";

std::string trim(const std::string& s) {
  const auto begin = s.find_first_not_of(" \t\r\n");
  if (begin == std::string::npos) return "";
  const auto end = s.find_last_not_of(" \t\r\n");
  return s.substr(begin, end - begin + 1);
}

std::string config_path(const std::function<std::string(const char*)>& env) {
  const std::string xdg = env("XDG_CONFIG_HOME");
  if (!xdg.empty()) return xdg + "/gonio/gonioctl.toml";
  const std::string home = env("HOME");
  if (!home.empty()) return home + "/.config/gonio/gonioctl.toml";
  return "";
}

// The config file holds two string keys; a small reader of `key = "value"` lines (comments and
// blank lines allowed) is enough and keeps gonioctl off a TOML dependency.
void read_config(const std::string& path, std::string& url, std::string& token_file) {
  std::ifstream in(path);
  if (!in) return;  // no config file is fine
  std::string line;
  int number = 0;
  while (std::getline(in, line)) {
    ++number;
    const auto hash = line.find('#');
    const std::string text = trim(hash == std::string::npos ? line : line.substr(0, hash));
    if (text.empty()) continue;
    const auto eq = text.find('=');
    const std::string where = path + ":" + std::to_string(number);
    if (eq == std::string::npos)
      throw ClientError(kExitUsage, where + ": expected key = \"value\" (keys: url, token_file)");
    const std::string key = trim(text.substr(0, eq));
    std::string value = trim(text.substr(eq + 1));
    if (value.size() < 2 || (value.front() != '"' && value.front() != '\'') || value.back() != value.front())
      throw ClientError(kExitUsage, where + ": the value of " + key + " must be a quoted string");
    value = value.substr(1, value.size() - 2);
    if (key == "url") {
      if (url.empty()) url = value;
    } else if (key == "token_file") {
      if (token_file.empty()) token_file = value;
    } else {
      throw ClientError(kExitUsage, where + ": unknown key '" + key + "' (keys: url, token_file)");
    }
  }
}

std::string start_hint(const std::string& url) {
  return "cannot reach goniod at " + url +
         ": is it running? Start it with `goniod --rig RIG.toml --db runs.sqlite --token-file TOKEN "
         "--listen 127.0.0.1:8750`, or point gonioctl at it with --url or GONIO_URL";
}

}  // namespace

ClientConfig ClientConfig::resolve(const Flags& flags) {
  return resolve(flags, [](const char* name) {
    const char* v = std::getenv(name);
    return std::string(v ? v : "");
  });
}

ClientConfig ClientConfig::resolve(const Flags& flags, const std::function<std::string(const char*)>& env) {
  ClientConfig c;
  c.url = flags.url.empty() ? env("GONIO_URL") : flags.url;
  c.token_file = flags.token_file.empty() ? env("GONIO_TOKEN_FILE") : flags.token_file;
  if (c.url.empty() || c.token_file.empty()) {
    const std::string path = config_path(env);
    if (!path.empty()) read_config(path, c.url, c.token_file);
  }
  if (c.url.empty()) c.url = kDefaultUrl;
  while (!c.url.empty() && c.url.back() == '/') c.url.pop_back();
  if (c.url.rfind("http://", 0) != 0)
    throw ClientError(kExitUsage, "bad url '" + c.url + "': expected http://HOST:PORT (goniod serves plain HTTP on loopback)");
  return c;
}

struct ApiClient::Impl {
  explicit Impl(const std::string& url) : http(url) {
    http.set_connection_timeout(2, 0);
    http.set_read_timeout(30, 0);
    http.set_write_timeout(10, 0);
  }
  httplib::Client http;
};

ApiClient::ApiClient(ClientConfig config) : config_(std::move(config)), impl_(std::make_unique<Impl>(config_.url)) {
  if (!impl_->http.is_valid()) throw ClientError(kExitUsage, "bad url '" + config_.url + "': expected http://HOST:PORT");
}

ApiClient::~ApiClient() = default;

std::string ApiClient::bearer() {
  if (!config_.token.empty()) return config_.token;
  if (config_.token_file.empty())
    throw ClientError(kExitUnauthorized,
                      "this command needs goniod's token: pass --token-file FILE (the file given to goniod "
                      "--token-file), or set GONIO_TOKEN_FILE");
  std::ifstream in(config_.token_file);
  if (!in)
    throw ClientError(kExitUnauthorized, "cannot read the token file " + config_.token_file +
                                             ": check the path and that you may read it (it is mode 600)");
  std::stringstream text;
  text << in.rdbuf();
  config_.token = trim(text.str());
  if (config_.token.empty())
    throw ClientError(kExitUnauthorized, "the token file " + config_.token_file + " is empty");
  return config_.token;
}

Result ApiClient::check(int status, const std::string& body, const std::string& what) {
  Result r;
  r.status = status;
  r.json = body.empty() ? nlohmann::json() : nlohmann::json::parse(body, nullptr, false);
  if (r.json.is_discarded()) r.json = nlohmann::json();
  if (status >= 200 && status < 300) return r;
  std::string message = "HTTP " + std::to_string(status);
  if (r.json.is_object() && r.json.contains("error") && r.json["error"].is_object()) {
    const auto& e = r.json["error"];
    message = e.value("message", message);
  }
  if (status == 401) {
    const std::string file = config_.token_file.empty() ? std::string("(none given)") : config_.token_file;
    throw ClientError(kExitUnauthorized, "goniod refused the token from " + file + ": " + message +
                                             " (use the token file goniod was started with)");
  }
  throw ClientError(kExitRefused, "goniod refused " + what + ": " + message);
}

Result ApiClient::get(const std::string& path) {
  auto res = impl_->http.Get(path.c_str());
  if (!res) throw ClientError(kExitUnreachable, start_hint(config_.url));
  return check(res->status, res->body, "GET " + path);
}

nlohmann::json ApiClient::get_all(const std::string& path, const std::string& key) {
  nlohmann::json all = get(path).json;
  if (!all.is_object() || !all.contains(key) || !all[key].is_array())
    throw ClientError(kExitRefused, "unexpected answer from goniod to GET " + path + ": no '" + key + "' list");
  const std::string join = path.find('?') == std::string::npos ? "?" : "&";
  nlohmann::json next = all.value("next", nlohmann::json());
  while (next.is_number_integer()) {
    const auto after = next.get<std::int64_t>();
    const std::string page_path = path + join + "after=" + std::to_string(after);
    const nlohmann::json page = get(page_path).json;
    if (!page.is_object() || !page.contains(key) || !page[key].is_array())
      throw ClientError(kExitRefused, "unexpected answer from goniod to GET " + page_path + ": no '" + key + "' list");
    for (const auto& row : page[key]) all[key].push_back(row);
    next = page.value("next", nlohmann::json());
    // A cursor that does not advance would loop for ever: a goniod bug, said as such.
    if (next.is_number_integer() && next.get<std::int64_t>() <= after)
      throw ClientError(kExitRefused, "goniod's pages of GET " + path + " do not advance (next " + next.dump() +
                                          " after " + std::to_string(after) + "): report this with goniod's version");
  }
  all["next"] = nullptr;
  return all;
}

Result ApiClient::post(const std::string& path, const nlohmann::json& body) {
  const httplib::Headers headers{{"Authorization", "Bearer " + bearer()}};
  auto res = impl_->http.Post(path.c_str(), headers, body.dump(), "application/json");
  if (!res) throw ClientError(kExitUnreachable, start_hint(config_.url));
  return check(res->status, res->body, "POST " + path);
}

void ApiClient::stream(const std::string& path,
                       const std::function<bool(std::int64_t, const std::string&, const nlohmann::json&)>& on_event,
                       const std::function<bool()>& keep_going) {
  int status = 0;
  std::string error_body, buffer;
  bool stopped = false;
  // One SSE frame: lines up to a blank line; we use id, event and data.
  auto dispatch = [&](const std::string& frame) {
    std::int64_t id = 0;
    std::string kind = "message", data;
    std::istringstream lines(frame);
    std::string line;
    while (std::getline(lines, line)) {
      if (line.rfind("id: ", 0) == 0) id = std::stoll(line.substr(4));
      else if (line.rfind("event: ", 0) == 0) kind = line.substr(7);
      else if (line.rfind("data: ", 0) == 0) data += line.substr(6);
    }
    if (data.empty()) return true;  // a keep-alive comment
    const auto json = nlohmann::json::parse(data, nullptr, false);
    return on_event(id, kind, json.is_discarded() ? nlohmann::json() : json);
  };
  auto res = impl_->http.Get(
      path.c_str(), httplib::Headers{},
      [&](const httplib::Response& response) {
        status = response.status;
        return true;
      },
      [&](const char* data, size_t length) {
        if (status != 200) {
          error_body.append(data, length);
          return true;
        }
        buffer.append(data, length);
        for (auto end = buffer.find("\n\n"); end != std::string::npos; end = buffer.find("\n\n")) {
          const std::string frame = buffer.substr(0, end);
          buffer.erase(0, end + 2);
          if (!dispatch(frame)) {
            stopped = true;
            return false;
          }
        }
        if (!keep_going()) {
          stopped = true;
          return false;
        }
        return true;
      });
  // A signal (Ctrl-C) may end the read with EINTR before the receiver sees it: that is a stop too.
  if (stopped || !keep_going()) return;
  if (status != 0 && status != 200) check(status, error_body, "GET " + path);
  if (!res) {
    if (status == 0) throw ClientError(kExitUnreachable, start_hint(config_.url));
    throw ClientError(kExitUnreachable, "lost the connection to goniod at " + config_.url + " (" +
                                            httplib::to_string(res.error()) + ")");
  }
}

}  // namespace gonio::cli
