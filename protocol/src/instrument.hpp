// [detector] and [monitor] of the rig file (rig.hpp DetectorConfig): one reader and one writer for
// both tables, with the model's profile (meter_profile.hpp) giving the defaults and the keys that
// apply. Internal to the rig parser (rig.cpp).
#pragma once

#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/protocol/rig.hpp"

namespace gonio::protocol::detail {

extern const Names<DetectorTransport> kTransports;
// Every key either table may hold; read_instrument refuses those the model does not use.
extern const std::vector<std::string> kInstrumentKeys;

DetectorConfig read_instrument(const TomlTable& in);
nlohmann::ordered_json instrument_json(const DetectorConfig& instrument);

}  // namespace gonio::protocol::detail
