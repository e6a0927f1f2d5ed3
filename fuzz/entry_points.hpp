// The fuzz targets' entry points (docs/fuzzing.md). Each takes arbitrary bytes, feeds them to one
// parser or decoder, checks what it can about an accepted result, and returns whether the input was
// accepted or refused. Every documented refusal (the parser's exception type, an error Result) is
// a normal outcome; anything else (another exception, a broken invariant, a sanitizer report) is a
// bug and ends the process. libFuzzer drives them from fuzz/*_fuzzer.cpp; the GoogleTest in
// tests/fuzz_regressions replays saved inputs through the same functions.
#pragma once

#include <cstddef>
#include <cstdint>
#include <span>
#include <string_view>

namespace gonio::fuzz {

enum class Outcome { accepted, refused };

using Bytes = std::span<const std::uint8_t>;

// protocol::submit_request_from_json and error_from_json on bytes parsed by nlohmann::json.
Outcome protocol_decoder(Bytes data);
// protocol::parse_rig on the bytes as a rig file; an accepted rig must survive to_toml round trip.
Outcome rig_parser(Bytes data);
// daemon::parse_plan against the example rig, then expand_plan on plans of bounded size.
Outcome plan_parser(Bytes data);
// drivers::parse_reading (first byte: range count) and parse_range_list on the rest.
Outcome detector_reply(Bytes data);
// drivers::modbus::decode_poll_block on a profile chosen by the first bytes, and decode_status.
Outcome modbus_status(Bytes data);

struct Target {
  std::string_view name;  // also the folder name under fuzz/corpus and tests/fuzz_regressions
  Outcome (*run)(Bytes);
};
std::span<const Target> targets();

}  // namespace gonio::fuzz
