// The control protocol's messages (docs/api.md), version 1: plain structs with a JSON codec.
// Degrees and seconds, as everywhere at the edges. No sockets here: goniod serves these over
// HTTP, gonioctl and the tests read them.
#pragma once

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

namespace gonio::protocol {

// Error codes of the API's error body {"error": {"code": ..., "message": ...}}.
enum class ErrorCode {
  bad_request,      // 400: malformed JSON, wrong types, unknown fields
  unauthorized,     // 401: missing or wrong bearer token
  not_found,        // 404
  method_not_allowed,  // 405: the path exists, the method does not (the answer's Allow header lists them)
  conflict,         // 409: the command does not fit the run's state
  too_large,        // 413
  unsupported_media_type,  // 415: a body that is not Content-Type: application/json
  plan_refused,     // 422: the plan does not fit the rig (nothing moved)
  internal,         // 500
  device_error,     // 502: a device did not confirm a command (an emergency stop not confirmed by every axis)
  unavailable,      // 503: a limit is reached (live event streams): try again later
};
// Every code, in declaration order. A code added to the enum and not here fails the build: a
// switch in messages.cpp with no default (-Wswitch) holds a static_assert per code that it is listed.
inline constexpr std::array kErrorCodes{
    ErrorCode::bad_request, ErrorCode::unauthorized, ErrorCode::not_found,
    ErrorCode::method_not_allowed, ErrorCode::conflict, ErrorCode::too_large,
    ErrorCode::unsupported_media_type, ErrorCode::plan_refused, ErrorCode::internal,
    ErrorCode::device_error, ErrorCode::unavailable};
const char* to_string(ErrorCode code);
int http_status(ErrorCode code);

struct ErrorMessage {
  ErrorCode code = ErrorCode::internal;
  std::string message;
};
nlohmann::json to_json(const ErrorMessage& e);
// Parses an error body; nullopt if the body is not one.
std::optional<ErrorMessage> error_from_json(const nlohmann::json& j);

// POST /v1/runs. Unknown fields are refused.
struct SubmitRequest {
  std::string plan_toml;
  std::string plan_name;  // optional: the file name, for messages
  bool dry_run = false;
};
// Throws std::invalid_argument naming the bad field.
SubmitRequest submit_request_from_json(const nlohmann::json& j);
nlohmann::json to_json(const SubmitRequest& r);

struct StatusMessage {
  int api_version = 1;
  std::string software_version;
  std::string rig;
  std::string state;  // idle | connecting | homing | running | paused | suspended
  std::int64_t run_id = 0;
  std::int64_t points_done = 0, points_total = 0;
  double rig_time = 0, estimated_left = 0, last_bsdf = 0;
  std::int64_t last_point = -1;
  std::string reason;
  bool estopped = false;
};

struct RunMessage {
  std::int64_t id = 0;
  std::string state, reason, plan_name, created_at, updated_at, software_version;
  std::int64_t cursor = 0, points = 0, samples = 0;
  double estimated_rig_time = 0;
  std::string plan_toml;  // only in GET /v1/runs/{id}
};

struct PlanCheckMessage {  // the answer to a dry run, and part of a submission's answer
  std::int64_t points = 0, masked = 0, dropped_by_symmetry = 0;
  double estimated_rig_time = 0, motion = 0, settle = 0, integration = 0, references = 0;
};

struct SampleMessage {
  std::int64_t run_id = 0, point = 0;
  double theta_i = 0, theta_o = 0, phi_o = 0;  // the planned point, degrees
  std::string lit_from, side;
  bool masked = false;
  double bsdf = 0, bsdf_sigma = 0, cos_corrected = 0;
  double raw_signal = 0, raw_std = 0, gain = 1;
  int range = 0, repeats = 0, retries = 0;
  double position_error = 0, rig_time = 0;
  std::uint32_t flags = 0;
  std::vector<std::string> flag_names;
  nlohmann::json readback;
  std::string taken_at;
};

struct EventMessage {
  std::int64_t id = 0, run_id = 0;
  std::string at, kind, message;
  nlohmann::json data;
};

NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(StatusMessage, api_version, software_version, rig, state, run_id,
                                   points_done, points_total, rig_time, estimated_left, last_bsdf,
                                   last_point, reason, estopped)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(RunMessage, id, state, reason, plan_name, created_at, updated_at,
                                   software_version, cursor, points, samples, estimated_rig_time,
                                   plan_toml)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(PlanCheckMessage, points, masked, dropped_by_symmetry,
                                   estimated_rig_time, motion, settle, integration, references)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(SampleMessage, run_id, point, theta_i, theta_o, phi_o, lit_from,
                                   side, masked, bsdf, bsdf_sigma, cos_corrected, raw_signal, raw_std,
                                   gain, range, repeats, retries, position_error, rig_time, flags,
                                   flag_names, readback, taken_at)
NLOHMANN_DEFINE_TYPE_NON_INTRUSIVE(EventMessage, id, run_id, at, kind, message, data)

}  // namespace gonio::protocol
