// Controller profile files (profiles/*.toml, docs/adding-a-device.md) and a rig file's per-axis
// overrides of them, on the one TOML reader. The result is the plain profile::ControllerProfile
// the drivers and gonio-sim take; every profile is checked against its family's needs
// (profile/families.hpp) here, with FILE:LINE:COL, before anything connects.
//
// A profile file:
//   [profile]      name, family, description, word_order, max_registers, function_codes
//   [registers]    NAME = ADDRESS | { address = A, words = N }
//   [commands]     NAME = CODE            [status_bits]  NAME = BIT
//   [alarm_bits]   NAME = { bit = B, text = "...", fatal = false }
//   [fault_codes]  NAME = VALUE           [exceptions]   NAME = CODE
//   [settings]     NAME = number | integer | string | boolean
// Overrides (a rig file's [axis.overrides]) take the same sections, and word_order,
// max_registers and function_codes at their top; they may only change keys the profile has.
#pragma once

#include <optional>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json_fwd.hpp>

#include "gonio/profile/controller_profile.hpp"
#include "gonio/protocol/toml_reader.hpp"

namespace gonio::protocol {

// "FILE:LINE:COL: what is wrong (what to do)", from the one TOML reader.
class ProfileError : public TomlError {
 public:
  explicit ProfileError(const TomlError& error) : TomlError(error) {}
};

// Parses and checks one profile file; throws ProfileError. `source_name` names it in messages
// and becomes the profile's `source`.
profile::ControllerProfile parse_profile(std::string_view text, const std::string& source_name);
profile::ControllerProfile load_profile(const std::string& path);

// The profiles compiled into the programs (profiles/*.toml), by their [profile] name.
std::optional<profile::ControllerProfile> builtin_profile(std::string_view name);
std::vector<std::string> builtin_profile_names();

// What a rig file's axis changes in its profile: only the keys given.
struct RegisterOverride {
  std::optional<std::uint16_t> address;
  std::optional<std::uint16_t> words;
  bool operator==(const RegisterOverride&) const = default;
};
struct AlarmOverride {
  std::optional<int> bit;
  std::optional<std::string> text;
  std::optional<bool> fatal;
  bool operator==(const AlarmOverride&) const = default;
};
struct ProfileOverrides {
  std::optional<profile::WordOrder> word_order;
  std::optional<int> max_registers;
  std::optional<std::vector<int>> function_codes;
  profile::Table<RegisterOverride> registers;
  profile::Table<std::uint16_t> commands;
  profile::Table<int> status_bits;
  profile::Table<AlarmOverride> alarm_bits;
  profile::Table<std::uint16_t> fault_codes;
  profile::Table<int> exceptions;
  profile::Table<profile::Setting> settings;
  bool empty() const;
  bool operator==(const ProfileOverrides&) const = default;
};

// Reads an override table against the profile it changes: a key the profile lacks is refused
// with the closest name (a typo must not pass as a new key). Throws TomlError.
ProfileOverrides read_profile_overrides(const TomlTable& table, const profile::ControllerProfile& base);
void apply_overrides(const ProfileOverrides& overrides, profile::ControllerProfile& target);
// The overrides as nested JSON (sections as objects), which the rig writer turns into dotted keys.
nlohmann::ordered_json to_json(const ProfileOverrides& overrides);

// The profile's section and key of a family problem, as a message ("registers.position: ...").
std::string describe_problem(const std::string& section, const std::string& key, const std::string& what);

}  // namespace gonio::protocol
