#include "gonio/protocol/messages.hpp"

#include <algorithm>
#include <stdexcept>

namespace gonio::protocol {

namespace {
consteval bool listed(ErrorCode c) { return std::ranges::find(kErrorCodes, c) != kErrorCodes.end(); }

// Never called: its switch has no default, so -Wswitch names a code added to the enum, and the
// case a new code needs asserts that kErrorCodes lists it.
[[maybe_unused]] constexpr void every_code_is_listed(ErrorCode code) {
  switch (code) {
    case ErrorCode::bad_request: static_assert(listed(ErrorCode::bad_request)); break;
    case ErrorCode::unauthorized: static_assert(listed(ErrorCode::unauthorized)); break;
    case ErrorCode::not_found: static_assert(listed(ErrorCode::not_found)); break;
    case ErrorCode::method_not_allowed: static_assert(listed(ErrorCode::method_not_allowed)); break;
    case ErrorCode::conflict: static_assert(listed(ErrorCode::conflict)); break;
    case ErrorCode::too_large: static_assert(listed(ErrorCode::too_large)); break;
    case ErrorCode::unsupported_media_type: static_assert(listed(ErrorCode::unsupported_media_type)); break;
    case ErrorCode::plan_refused: static_assert(listed(ErrorCode::plan_refused)); break;
    case ErrorCode::device_error: static_assert(listed(ErrorCode::device_error)); break;
    case ErrorCode::unavailable: static_assert(listed(ErrorCode::unavailable)); break;
    case ErrorCode::internal: static_assert(listed(ErrorCode::internal)); break;
  }
}
}  // namespace

const char* to_string(ErrorCode code) {
  switch (code) {
    case ErrorCode::bad_request: return "bad_request";
    case ErrorCode::unauthorized: return "unauthorized";
    case ErrorCode::not_found: return "not_found";
    case ErrorCode::method_not_allowed: return "method_not_allowed";
    case ErrorCode::unsupported_media_type: return "unsupported_media_type";
    case ErrorCode::conflict: return "conflict";
    case ErrorCode::too_large: return "too_large";
    case ErrorCode::plan_refused: return "plan_refused";
    case ErrorCode::internal: return "internal";
    case ErrorCode::device_error: return "device_error";
    case ErrorCode::unavailable: return "unavailable";
  }
  return "internal";
}

int http_status(ErrorCode code) {
  switch (code) {
    case ErrorCode::bad_request: return 400;
    case ErrorCode::unauthorized: return 401;
    case ErrorCode::not_found: return 404;
    case ErrorCode::method_not_allowed: return 405;
    case ErrorCode::unsupported_media_type: return 415;
    case ErrorCode::conflict: return 409;
    case ErrorCode::too_large: return 413;
    case ErrorCode::plan_refused: return 422;
    case ErrorCode::internal: return 500;
    case ErrorCode::device_error: return 502;
    case ErrorCode::unavailable: return 503;
  }
  return 500;
}

nlohmann::json to_json(const ErrorMessage& e) {
  return {{"error", {{"code", to_string(e.code)}, {"message", e.message}}}};
}

std::optional<ErrorMessage> error_from_json(const nlohmann::json& j) {
  if (!j.is_object() || !j.contains("error") || !j["error"].is_object()) return std::nullopt;
  const auto& e = j["error"];
  ErrorMessage out;
  // A field of another type (a reply from something that is not goniod) reads as absent:
  // value() would throw nlohmann's type_error at whoever reads the reply.
  auto text = [&](const char* key, const char* otherwise) {
    return e.contains(key) && e[key].is_string() ? e[key].get<std::string>() : std::string(otherwise);
  };
  const std::string code = text("code", "internal");
  for (ErrorCode c : kErrorCodes)
    if (code == to_string(c)) out.code = c;
  out.message = text("message", "");
  return out;
}

SubmitRequest submit_request_from_json(const nlohmann::json& j) {
  if (!j.is_object()) throw std::invalid_argument("the body must be a JSON object");
  SubmitRequest r;
  for (const auto& [key, value] : j.items()) {
    if (key == "plan_toml") {
      if (!value.is_string()) throw std::invalid_argument("'plan_toml' must be a string");
      r.plan_toml = value.get<std::string>();
    } else if (key == "plan_name") {
      if (!value.is_string()) throw std::invalid_argument("'plan_name' must be a string");
      r.plan_name = value.get<std::string>();
    } else if (key == "dry_run") {
      if (!value.is_boolean()) throw std::invalid_argument("'dry_run' must be true or false");
      r.dry_run = value.get<bool>();
    } else {
      throw std::invalid_argument("unknown field '" + key + "' (known: plan_toml, plan_name, dry_run)");
    }
  }
  if (r.plan_toml.empty()) throw std::invalid_argument("missing field 'plan_toml' (the plan file's text)");
  return r;
}

nlohmann::json to_json(const SubmitRequest& r) {
  return {{"plan_toml", r.plan_toml}, {"plan_name", r.plan_name}, {"dry_run", r.dry_run}};
}

}  // namespace gonio::protocol
