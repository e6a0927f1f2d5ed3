// Entry points of the fuzz targets (see entry_points.hpp). A check that fails here prints what
// broke and aborts, so libFuzzer saves the input as a crash.
#include "entry_points.hpp"

#include <array>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <optional>
#include <stdexcept>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "gonio/daemon/plan.hpp"
#include "gonio/drivers/modbus_family.hpp"
#include "gonio/drivers/modbus_profile.hpp"
#include "gonio/profile/families.hpp"
#include "gonio/protocol/profile_file.hpp"
#include "gonio/drivers/scpi_detector.hpp"
#include "gonio/protocol/messages.hpp"
#include "gonio/protocol/rig.hpp"

#ifndef GONIO_EXAMPLE_RIG
#error "GONIO_EXAMPLE_RIG must name rigs/single-interface.toml"
#endif

namespace gonio::fuzz {
namespace {

[[noreturn]] void broken(const char* what) {
  std::fprintf(stderr, "fuzz invariant broken: %s\n", what);
  std::abort();
}

void require(bool condition, const char* what) {
  if (!condition) broken(what);
}

std::string_view as_text(Bytes data) {
  return {reinterpret_cast<const char*>(data.data()), data.size()};
}

// The SCPI number grammar the detector protocol documents: [+-] digits [. digits] [(e|E) [+-] digits],
// with at least one mantissa digit. Written independently of the driver so the two can disagree.
bool is_decimal_number(std::string_view s) {
  std::size_t k = 0;
  auto digits = [&] {
    const std::size_t start = k;
    while (k < s.size() && s[k] >= '0' && s[k] <= '9') ++k;
    return k - start;
  };
  if (k < s.size() && (s[k] == '+' || s[k] == '-')) ++k;
  std::size_t mantissa = digits();
  if (k < s.size() && s[k] == '.') {
    ++k;
    mantissa += digits();
  }
  if (mantissa == 0) return false;
  if (k < s.size() && (s[k] == 'e' || s[k] == 'E')) {
    ++k;
    if (k < s.size() && (s[k] == '+' || s[k] == '-')) ++k;
    if (digits() == 0) return false;
  }
  return k == s.size();
}

const protocol::Rig& example_rig() {
  static const protocol::Rig rig = protocol::load_rig(GONIO_EXAMPLE_RIG);
  return rig;
}

}  // namespace

Outcome protocol_decoder(Bytes data) {
  const auto j = nlohmann::json::parse(data.begin(), data.end(), nullptr, /*allow_exceptions=*/false);
  if (j.is_discarded()) return Outcome::refused;
  Outcome outcome = Outcome::refused;
  try {
    const protocol::SubmitRequest r = protocol::submit_request_from_json(j);
    require(!r.plan_toml.empty(), "an accepted submission has a plan");
    // What the client library sends must decode to the same request.
    const protocol::SubmitRequest back = protocol::submit_request_from_json(protocol::to_json(r));
    require(back.plan_toml == r.plan_toml && back.plan_name == r.plan_name && back.dry_run == r.dry_run,
            "SubmitRequest round trip");
    outcome = Outcome::accepted;
  } catch (const std::invalid_argument&) {
    // The documented refusal: a 400 naming the field.
  }
  if (const auto e = protocol::error_from_json(j)) {
    const auto back = protocol::error_from_json(protocol::to_json(*e));
    require(back && back->code == e->code && back->message == e->message, "ErrorMessage round trip");
    outcome = Outcome::accepted;
  }
  return outcome;
}

Outcome rig_parser(Bytes data) {
  protocol::Rig rig;
  try {
    rig = protocol::parse_rig(as_text(data), "fuzz.toml");
  } catch (const protocol::RigError&) {
    return Outcome::refused;
  }
  // A valid rig must write out to a file that is valid again (goniod and gonio-sim exchange it).
  try {
    const protocol::Rig back = protocol::parse_rig(protocol::to_toml(rig), "round-trip.toml");
    require(back.axes.size() == rig.axes.size() && back.name == rig.name, "rig round trip");
  } catch (const protocol::RigError& e) {
    std::fprintf(stderr, "to_toml output refused: %s\n", e.what());
    broken("to_toml wrote a rig file parse_rig refuses");
  }
  (void)protocol::to_json(rig).dump();
  return Outcome::accepted;
}

Outcome plan_parser(Bytes data) {
  const protocol::Rig& rig = example_rig();
  daemon::Plan plan;
  try {
    plan = daemon::parse_plan(as_text(data), "fuzz-plan.toml", rig);
  } catch (const daemon::PlanError&) {
    return Outcome::refused;
  }
  // The planner's own count, before anything is expanded: valid plans of many points are a
  // benchmark question, not a parsing one, so the fuzzer does not spend its time on them.
  daemon::PointCount count;
  try {
    count = daemon::count_points(plan);
  } catch (const daemon::PlanError&) {
    return Outcome::refused;  // a step that gives no countable number of points
  }
  if (count.total > 3000) return Outcome::accepted;
  daemon::ExpandedPlan expanded;
  try {
    expanded = daemon::expand_plan(plan, rig);
  } catch (const daemon::PlanError&) {
    return Outcome::refused;  // unreachable or refused points: a 422, nothing moved
  }
  // The count is what goniod refuses a plan by: it must never be below what is expanded.
  require(expanded.points.size() + static_cast<std::size_t>(expanded.dropped_by_symmetry) <= count.total,
          "count_points is an upper bound of the expanded points");
  // The safety promise: no point that will be measured asks an axis to leave its soft limits.
  for (const daemon::SweepPoint& p : expanded.points) {
    if (p.masked) continue;
    for (const protocol::AxisConfig& axis : rig.axes) {
      double target = 0;
      switch (axis.role) {
        case protocol::AxisRole::sample_rotation: target = p.axes.sample; break;
        case protocol::AxisRole::detector_arm: target = p.axes.detector; break;
        case protocol::AxisRole::detector_elevation: target = p.axes.detector_elevation; break;
        case protocol::AxisRole::sample_azimuth: target = p.axes.sample_azimuth; break;
      }
      // 1e-9 rad: rounding of the inverse kinematics at a limit, far below one motor step.
      require(std::isfinite(target) && target >= axis.soft_limits.min - 1e-9 &&
                  target <= axis.soft_limits.max + 1e-9,
              "expand_plan kept a point outside an axis's soft limits");
    }
  }
  require(std::isfinite(expanded.estimate.total()) && expanded.estimate.total() >= 0,
          "plan estimate is finite and not negative");
  return Outcome::accepted;
}

Outcome detector_reply(Bytes data) {
  if (data.empty()) return Outcome::refused;
  const std::size_t range_count = data[0] % 10;  // 0..9 ranges, 0 included (nothing valid then)
  const std::string_view reply = as_text(data.subspan(1));
  Outcome outcome = Outcome::refused;
  if (const auto r = drivers::parse_reading(reply, range_count)) {
    require(std::isfinite(r->value), "reading value is finite");
    require(r->range >= 0 && static_cast<std::size_t>(r->range) < range_count, "reading range in bounds");
    const std::string_view value = reply.substr(0, reply.find(','));
    require(is_decimal_number(value), "accepted reading value is a decimal number");
    outcome = Outcome::accepted;
  }
  if (const auto ranges = drivers::parse_range_list(reply)) {
    require(!ranges->empty(), "a range list has a range");
    for (std::size_t k = 0; k < ranges->size(); ++k) {
      require(std::isfinite((*ranges)[k]) && (*ranges)[k] > 0, "full scales are positive");
      require(k == 0 || (*ranges)[k] > (*ranges)[k - 1], "full scales increase");
    }
    outcome = Outcome::accepted;
  }
  return outcome;
}

Outcome modbus_status(Bytes data) {
  // Header: flags, STATUS address, POSITION address (u16 each, little end first), steps per degree.
  if (data.size() < 7) return Outcome::refused;
  namespace mb = drivers::modbus;
  static const profile::ControllerProfile builtin = *protocol::builtin_profile("gonio-default");
  profile::ControllerProfile p = builtin;
  const std::uint8_t flags = data[0];
  p.word_order = (flags & 1) ? mb::WordOrder::low_first : mb::WordOrder::high_first;
  if (flags & 2) {  // a custom map; otherwise the built-in gonio-default addresses
    p.registers["status"].address = static_cast<std::uint16_t>(data[1] | (data[2] << 8));
    p.registers["position"].address = static_cast<std::uint16_t>(data[3] | (data[4] << 8));
  }
  const auto steps = static_cast<std::uint16_t>(data[5] | (data[6] << 8));
  mb::AxisScale scale;
  scale.steps_per_degree = (flags & 4) ? steps / 16.0 : 1000.0;
  if (scale.validate()) return Outcome::refused;
  const auto checked = profile::gonio_default_map(p);
  const auto* map = std::get_if<profile::GonioDefaultMap>(&checked);
  if (!map) return Outcome::refused;

  std::vector<std::uint16_t> block;
  for (std::size_t k = 7; k + 1 < data.size(); k += 2)
    block.push_back(static_cast<std::uint16_t>((data[k] << 8) | data[k + 1]));
  // Mostly a block of the right length (what libmodbus returns), sometimes whatever came.
  if (!(flags & 8)) block.resize(map->poll_block_count(), 0);

  const auto decoded = mb::decode_poll_block(block, *map, scale.steps_per_radian());
  if (!decoded) {
    require(block.size() != map->poll_block_count(), "a block of the right length decodes");
    return Outcome::refused;
  }
  const std::size_t base = map->poll_block_start();
  const std::uint16_t status = block.at(map->status - base);
  const std::size_t at = map->position - base;
  require(decoded->position_steps == mb::decode_i32(block.at(at), block.at(at + 1), map->word_order),
          "POSITION decodes from its two registers");
  const drivers::AxisState& s = decoded->state;
  require(std::isfinite(s.position), "position is finite");
  require(s.moving == ((status & map->bit.moving) != 0), "moving bit");
  require(!(s.moving && s.in_position), "a moving axis is not in position");
  require(!(decoded->rebooted && s.homed), "a rebooted axis is not homed");
  require(s.faults.limit == (decoded->limit_low || decoded->limit_high), "limit fault");
  const mb::DecodedStatus direct = mb::decode_status(status, decoded->position_steps, scale.steps_per_radian(), *map);
  require(direct.state.position == s.position, "decode_status agrees with decode_poll_block");
  return Outcome::accepted;
}

std::span<const Target> targets() {
  static constexpr std::array<Target, 5> all{{
      {"protocol_decoder", protocol_decoder},
      {"rig_parser", rig_parser},
      {"plan_parser", plan_parser},
      {"detector_reply", detector_reply},
      {"modbus_status", modbus_status},
  }};
  return all;
}

}  // namespace gonio::fuzz
