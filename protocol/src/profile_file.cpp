// Controller profile files and per-axis overrides (profile_file.hpp), on the one TOML reader.
#include "gonio/protocol/profile_file.hpp"

#include <algorithm>
#include <cctype>
#include <cmath>

#include <nlohmann/json.hpp>

#include "gonio/profile/embedded.hpp"
#include "gonio/profile/families.hpp"

namespace gonio::protocol {
namespace {

namespace gpr = gonio::profile;

const std::vector<std::string> kSections = {"registers",   "commands",   "status_bits", "alarm_bits",
                                            "fault_codes", "exceptions", "settings"};
const std::vector<std::string> kHeadKeys = {"name", "family", "description", "word_order", "max_registers",
                                            "function_codes"};
const Names<gpr::WordOrder> kWordOrders = {{"high_first", gpr::WordOrder::high_first},
                                           {"low_first", gpr::WordOrder::low_first}};
const IntRange kAddress{0, 65535};
const IntRange kWords{1, 32};
const IntRange kCode{0, 65535};
const IntRange kBit{0, 31};
const IntRange kException{1, 255};

std::string join(const std::vector<std::string>& words) {
  std::string out;
  for (const auto& w : words) out += (out.empty() ? "" : ", ") + w;
  return out;
}

std::vector<int> function_codes(const TomlTable& in) {
  const auto values = in.numbers("function_codes", Count{1, 16}, Range{.min = 1, .max = 127, .unit = "(function codes)"});
  std::vector<int> codes;
  for (std::size_t i = 0; i < values->size(); ++i) {
    const double v = (*values)[i];
    if (v != std::floor(v))
      in.fail_at(in.place("function_codes", i), "function_codes holds " + format_number(v) + ", not an integer",
                 "list function codes as integers, e.g. [3, 6, 16]");
    codes.push_back(static_cast<int>(v));
  }
  return codes;
}

RegisterOverride read_register(const TomlTable& section, const std::string& key) {
  RegisterOverride r;
  if (section.kind(key) == TomlTable::Kind::table) {
    const TomlTable t = *section.table(key, {"address", "words"});
    if (const auto a = t.integer("address", kAddress)) r.address = static_cast<std::uint16_t>(*a);
    if (const auto w = t.integer("words", kWords)) r.words = static_cast<std::uint16_t>(*w);
    return r;
  }
  if (section.kind(key) != TomlTable::Kind::integer)
    section.fail(key, "register " + key + " in [" + section.name() + "] is neither an address nor a table",
                 "write " + key + " = ADDRESS or " + key + " = { address = ADDRESS, words = 2 }");
  r.address = static_cast<std::uint16_t>(*section.integer(key, kAddress));
  return r;
}

AlarmOverride read_alarm(const TomlTable& section, const std::string& key) {
  AlarmOverride a;
  if (section.kind(key) == TomlTable::Kind::integer) {
    a.bit = static_cast<int>(*section.integer(key, kBit));
    return a;
  }
  if (section.kind(key) != TomlTable::Kind::table)
    section.fail(key, "alarm bit " + key + " in [" + section.name() + "] is neither a bit nor a table",
                 "write " + key + " = { bit = 0, text = \"what it means\", fatal = false }");
  const TomlTable t = *section.table(key, {"bit", "text", "fatal"});
  if (const auto b = t.integer("bit", kBit)) a.bit = static_cast<int>(*b);
  a.text = t.string("text");
  a.fatal = t.boolean("fatal");
  return a;
}

gpr::Setting read_setting(const TomlTable& section, const std::string& key) {
  switch (section.kind(key)) {
    case TomlTable::Kind::boolean: return *section.boolean(key);
    case TomlTable::Kind::integer: return *section.integer(key);
    case TomlTable::Kind::floating: return *section.number(key);
    case TomlTable::Kind::string: return *section.string(key);
    default:
      section.fail(key, "setting " + key + " in [" + section.name() + "] is not a number, string or boolean",
                   "write a single value");
  }
}

// The keys of one section, checked against `known` when it is given (overrides).
std::vector<std::string> section_keys(const TomlTable& section, const std::vector<std::string>* known,
                                      const std::string& profile_name) {
  const std::vector<std::string> keys = section.keys();
  if (known) {
    for (const std::string& key : keys) {
      if (std::find(known->begin(), known->end(), key) != known->end()) continue;
      const std::string suggestion = closest_name(key, *known);
      section.fail(key, "profile '" + profile_name + "' has no " + key + " in [" + section.name() + "] to override",
                   (suggestion.empty() ? "" : "did you mean '" + suggestion + "'? ") + "its keys: " + join(*known) +
                       "; for a map of your own give the axis a profile_file");
    }
  }
  return keys;
}

template <typename T>
std::vector<std::string> names_of(const gpr::Table<T>& table) {
  std::vector<std::string> out;
  for (const auto& [key, value] : table) {
    (void)value;
    out.push_back(key);
  }
  return out;
}

// Reads the seven sections of `in` into `out`; with `base`, only the keys base has.
void read_sections(const TomlTable& in, const gpr::ControllerProfile* base, const std::string& profile_name,
                   ProfileOverrides& out) {
  auto section = [&](const char* name) { return in.open_table(name); };
  auto known = [&](const auto& table, std::vector<std::string>& storage) -> const std::vector<std::string>* {
    if (!base) return nullptr;
    storage = names_of(table);
    return &storage;
  };
  std::vector<std::string> names;
  if (const auto s = section("registers"))
    for (const auto& key : section_keys(*s, known(base ? base->registers : gpr::Table<gpr::Register>{}, names), profile_name))
      out.registers[key] = read_register(*s, key);
  if (const auto s = section("commands"))
    for (const auto& key : section_keys(*s, known(base ? base->commands : gpr::Table<std::uint16_t>{}, names), profile_name))
      out.commands[key] = static_cast<std::uint16_t>(*s->integer(key, kCode));
  if (const auto s = section("status_bits"))
    for (const auto& key : section_keys(*s, known(base ? base->status_bits : gpr::Table<int>{}, names), profile_name))
      out.status_bits[key] = static_cast<int>(*s->integer(key, kBit));
  if (const auto s = section("alarm_bits"))
    for (const auto& key : section_keys(*s, known(base ? base->alarm_bits : gpr::Table<gpr::AlarmBit>{}, names), profile_name))
      out.alarm_bits[key] = read_alarm(*s, key);
  if (const auto s = section("fault_codes"))
    for (const auto& key : section_keys(*s, known(base ? base->fault_codes : gpr::Table<std::uint16_t>{}, names), profile_name))
      out.fault_codes[key] = static_cast<std::uint16_t>(*s->integer(key, kCode));
  if (const auto s = section("exceptions"))
    for (const auto& key : section_keys(*s, known(base ? base->exceptions : gpr::Table<int>{}, names), profile_name))
      out.exceptions[key] = static_cast<int>(*s->integer(key, kException));
  if (const auto s = section("settings")) {
    for (const auto& key : section_keys(*s, known(base ? base->settings : gpr::Table<gpr::Setting>{}, names), profile_name)) {
      gpr::Setting value = read_setting(*s, key);
      if (base) {  // the type the profile gives the setting (an integer is a number too)
        const gpr::Setting& was = base->settings.find(key)->second;
        if (std::holds_alternative<double>(was) && std::holds_alternative<std::int64_t>(value))
          value = static_cast<double>(std::get<std::int64_t>(value));
        if (was.index() != value.index())
          s->fail(key, "setting " + key + " of profile '" + profile_name + "' has another type",
                  "write it as the profile does (see its file)");
      }
      out.settings[key] = value;
    }
  }
}

// Where a family problem points in a profile file: the key, else its section, else [profile].
SourcePlace problem_place(const TomlTable& root, const gpr::ProfileProblem& problem) {
  if (problem.section == "profile") {
    if (const auto head = root.open_table("profile")) return head->place(problem.key);
    return root.place();
  }
  if (const auto s = root.open_table(problem.section)) return problem.key.empty() ? s->place() : s->place(problem.key);
  if (const auto head = root.open_table("profile")) return head->place();
  return root.place();
}

gpr::ControllerProfile read_profile(const TomlTable& root) {
  std::vector<std::string> top = kSections;
  top.insert(top.begin(), "profile");
  root.refuse_unknown_keys(top);
  const TomlTable head = root.table("profile", kHeadKeys, Required("add [profile] with name and family"));
  gpr::ControllerProfile p;
  p.source = root.file();
  p.name = head.string("name", Required("name the profile, e.g. name = \"acme-stepper\""));
  const bool name_ok = !p.name.empty() && std::all_of(p.name.begin(), p.name.end(), [](unsigned char c) {
    return std::islower(c) || std::isdigit(c) || c == '-';
  });
  if (!name_ok)
    head.fail("name", "profile name \"" + p.name + "\" is not lower-case letters, digits and '-'",
              "name it like \"applied-motion\"");
  p.family = head.string("family", Required("name the family whose strategy speaks it: " + join(gpr::known_families())));
  if (std::find(gpr::known_families().begin(), gpr::known_families().end(), p.family) == gpr::known_families().end()) {
    const std::string suggestion = closest_name(p.family, gpr::known_families());
    head.fail("family", "unknown controller family \"" + p.family + "\"",
              (suggestion.empty() ? "" : "did you mean \"" + suggestion + "\"? ") + "known families: " +
                  join(gpr::known_families()) + " (docs/adding-a-device.md says what a new one needs)");
  }
  p.description = head.string("description", std::string());
  p.word_order = head.choice("word_order", kWordOrders, Required("word_order = \"high_first\" or \"low_first\""));
  p.max_registers = static_cast<int>(head.integer("max_registers", Required("give the registers one request may read, e.g. 125"), IntRange{1, 125}));
  if (head.has("function_codes")) p.function_codes = function_codes(head);

  ProfileOverrides sections;
  read_sections(root, nullptr, p.name, sections);
  for (const auto& [key, r] : sections.registers) {
    if (!r.address) {
      const TomlTable s = *root.open_table("registers");
      s.fail(key, "register " + key + " has no address", "write " + key + " = { address = A, words = N }");
    }
    p.registers[key] = {*r.address, r.words.value_or(1)};
  }
  for (const auto& [key, a] : sections.alarm_bits) {
    if (!a.bit) {
      const TomlTable s = *root.open_table("alarm_bits");
      s.fail(key, "alarm " + key + " has no bit", "write " + key + " = { bit = B, text = \"...\" }");
    }
    p.alarm_bits[key] = {*a.bit, a.text.value_or(key), a.fatal.value_or(false)};
  }
  p.commands = sections.commands;
  p.status_bits = sections.status_bits;
  p.fault_codes = sections.fault_codes;
  p.exceptions = sections.exceptions;
  p.settings = sections.settings;
  if (const auto problem = gpr::check_profile(p))
    root.fail_at(problem_place(root, *problem), describe_problem(problem->section, problem->key, problem->what),
                 "fix the profile file (docs/adding-a-device.md)");
  return p;
}

}  // namespace

std::string describe_problem(const std::string& section, const std::string& key, const std::string& what) {
  return section + (key.empty() ? "" : "." + key) + ": " + what;
}

gpr::ControllerProfile parse_profile(std::string_view text, const std::string& source_name) {
  try {
    return read_profile(parse_toml(text, source_name));
  } catch (const TomlError& error) {
    throw ProfileError(error);
  }
}

gpr::ControllerProfile load_profile(const std::string& path) {
  std::string text;
  try {
    text = read_toml_file(path, "profile file");
  } catch (const TomlError& error) {
    throw ProfileError(error);
  }
  return parse_profile(text, path);
}

namespace {
// Parsed once. A built-in profile that did not parse would be a build defect (protocol_test_profile
// parses each): it throws here like any other profile, and again at the next call.
const std::vector<gpr::ControllerProfile>& builtins() {
  static const std::vector<gpr::ControllerProfile> profiles = [] {
    std::vector<gpr::ControllerProfile> out;
    for (const gpr::EmbeddedProfile& embedded : gpr::embedded_profiles())
      out.push_back(parse_profile(embedded.text, std::string("built-in profiles/") + embedded.file));
    return out;
  }();
  return profiles;
}
}  // namespace

std::optional<gpr::ControllerProfile> builtin_profile(std::string_view name) {
  for (const gpr::ControllerProfile& p : builtins())
    if (p.name == name) return p;
  return std::nullopt;
}

std::vector<std::string> builtin_profile_names() {
  std::vector<std::string> names;
  for (const gpr::ControllerProfile& p : builtins()) names.push_back(p.name);
  return names;
}

bool ProfileOverrides::empty() const { return *this == ProfileOverrides{}; }

ProfileOverrides read_profile_overrides(const TomlTable& table, const gpr::ControllerProfile& base) {
  std::vector<std::string> known = kSections;
  known.insert(known.begin(), {"word_order", "max_registers", "function_codes"});
  table.refuse_unknown_keys(known);
  ProfileOverrides o;
  o.word_order = table.choice("word_order", kWordOrders);
  if (const auto m = table.integer("max_registers", IntRange{1, 125})) o.max_registers = static_cast<int>(*m);
  if (table.has("function_codes")) o.function_codes = function_codes(table);
  read_sections(table, &base, base.name, o);
  return o;
}

void apply_overrides(const ProfileOverrides& o, gpr::ControllerProfile& p) {
  if (o.word_order) p.word_order = *o.word_order;
  if (o.max_registers) p.max_registers = *o.max_registers;
  if (o.function_codes) p.function_codes = *o.function_codes;
  for (const auto& [key, r] : o.registers) {
    gpr::Register& target = p.registers[key];
    if (r.address) target.address = *r.address;
    if (r.words) target.words = *r.words;
  }
  for (const auto& [key, a] : o.alarm_bits) {
    gpr::AlarmBit& target = p.alarm_bits[key];
    if (a.bit) target.bit = *a.bit;
    if (a.text) target.text = *a.text;
    if (a.fatal) target.fatal = *a.fatal;
  }
  for (const auto& [key, v] : o.commands) p.commands[key] = v;
  for (const auto& [key, v] : o.status_bits) p.status_bits[key] = v;
  for (const auto& [key, v] : o.fault_codes) p.fault_codes[key] = v;
  for (const auto& [key, v] : o.exceptions) p.exceptions[key] = v;
  for (const auto& [key, v] : o.settings) p.settings[key] = v;
}

nlohmann::ordered_json to_json(const ProfileOverrides& o) {
  nlohmann::ordered_json j = nlohmann::ordered_json::object();
  if (o.word_order) j["word_order"] = gpr::to_string(*o.word_order);
  if (o.max_registers) j["max_registers"] = *o.max_registers;
  if (o.function_codes) j["function_codes"] = *o.function_codes;
  for (const auto& [key, r] : o.registers) {
    nlohmann::ordered_json e = nlohmann::ordered_json::object();
    if (r.address) e["address"] = *r.address;
    if (r.words) e["words"] = *r.words;
    j["registers"][key] = e;
  }
  for (const auto& [key, v] : o.commands) j["commands"][key] = v;
  for (const auto& [key, v] : o.status_bits) j["status_bits"][key] = v;
  for (const auto& [key, a] : o.alarm_bits) {
    nlohmann::ordered_json e = nlohmann::ordered_json::object();
    if (a.bit) e["bit"] = *a.bit;
    if (a.text) e["text"] = *a.text;
    if (a.fatal) e["fatal"] = *a.fatal;
    j["alarm_bits"][key] = e;
  }
  for (const auto& [key, v] : o.fault_codes) j["fault_codes"][key] = v;
  for (const auto& [key, v] : o.exceptions) j["exceptions"][key] = v;
  for (const auto& [key, v] : o.settings)
    std::visit([&, k = key](const auto& value) { j["settings"][k] = value; }, v);
  return j;
}

}  // namespace gonio::protocol
