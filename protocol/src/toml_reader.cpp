// The TOML table reader (toml_reader.hpp) over toml++.
#include "gonio/protocol/toml_reader.hpp"

#include <algorithm>
#include <charconv>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <toml++/toml.h>

namespace gonio::protocol {

struct TomlTable::State {
  std::shared_ptr<const toml::table> document;  // keeps the parse alive for every view
  const toml::table* table = nullptr;
  std::string file;
  std::string name;
  bool root = false;
  SourcePlace fallback;  // where an implicit table (no header of its own) points
};

namespace {

SourcePlace place_of(const toml::source_region& region) {
  return {static_cast<int>(region.begin.line), static_cast<int>(region.begin.column)};
}

std::string join(const std::vector<std::string>& words, const char* separator = ", ") {
  std::string out;
  for (const auto& word : words) {
    if (!out.empty()) out += separator;
    out += word;
  }
  return out;
}

std::size_t edit_distance(std::string_view a, std::string_view b) {
  std::vector<std::size_t> row(b.size() + 1);
  for (std::size_t j = 0; j <= b.size(); ++j) row[j] = j;
  for (std::size_t i = 1; i <= a.size(); ++i) {
    std::size_t diagonal = row[0];
    row[0] = i;
    for (std::size_t j = 1; j <= b.size(); ++j) {
      const std::size_t above = row[j];
      const std::size_t substitution = diagonal + (a[i - 1] == b[j - 1] ? 0 : 1);
      row[j] = std::min({row[j] + 1, row[j - 1] + 1, substitution});
      diagonal = above;
    }
  }
  return row[b.size()];
}

const char* type_name(const toml::node& node) {
  switch (node.type()) {
    case toml::node_type::string: return "a string";
    case toml::node_type::integer: return "an integer";
    case toml::node_type::floating_point: return "a float";
    case toml::node_type::boolean: return "a boolean";
    case toml::node_type::array: return "an array";
    case toml::node_type::table: return "a table";
    default: return "a date or time";
  }
}

// A value as the operator wrote it, for messages.
std::string quoted(const std::string& text) { return "\"" + text + "\""; }

std::string format_integer(std::int64_t value) { return std::to_string(value); }

}  // namespace

// ---- TomlError and helpers -----------------------------------------------------------------

std::string toml_message(const std::string& file, SourcePlace at, const std::string& problem,
                         const std::string& advice) {
  std::string message = file;
  if (at.line > 0) message += ":" + std::to_string(at.line) + ":" + std::to_string(at.column);
  message += ": " + problem;
  if (!advice.empty()) message += " (" + advice + ")";
  return message;
}

TomlError::TomlError(std::string file, SourcePlace at, std::string problem, std::string advice)
    : std::runtime_error(toml_message(file, at, problem, advice)),
      file_(std::move(file)),
      at_(at),
      problem_(std::move(problem)),
      advice_(std::move(advice)) {}

TomlError::TomlError(std::string file, std::string message)
    : std::runtime_error(message), file_(std::move(file)), problem_(std::move(message)) {}

std::string closest_name(std::string_view word, const std::vector<std::string>& candidates) {
  std::string best;
  std::size_t best_distance = std::numeric_limits<std::size_t>::max();
  for (const auto& candidate : candidates) {
    const std::size_t distance = edit_distance(word, candidate);
    if (distance < best_distance) {
      best_distance = distance;
      best = candidate;
    }
  }
  // Further than this, the word is not a typo of the candidate and a suggestion misleads.
  const std::size_t close_enough = std::max<std::size_t>(2, word.size() / 3);
  return best_distance <= close_enough ? best : std::string();
}

std::string format_number(double value) {
  char buffer[64];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, value);
  std::string text(buffer, result.ptr);
  if (text.find_first_of(".eEn") == std::string::npos) text += ".0";
  return text;
}

bool Range::contains(double value) const {
  const bool above_min = min_open ? value > min : value >= min;
  const bool below_max = max_open ? value < max : value <= max;
  return above_min && below_max;
}

namespace {

// A bound as people write it: "0", "3600", "1e-06" (no ".0": it is not a value in the file).
std::string bound(double value) {
  char buffer[64];
  const auto result = std::to_chars(buffer, buffer + sizeof buffer, value);
  return std::string(buffer, result.ptr);
}

}  // namespace

std::string Range::interval() const {
  const bool has_min = std::isfinite(min), has_max = std::isfinite(max);
  if (has_min && has_max)
    return std::string(min_open ? "(" : "[") + bound(min) + ", " + bound(max) + (max_open ? ")" : "]");
  if (has_min) return std::string(min_open ? "> " : ">= ") + bound(min);
  if (has_max) return std::string(max_open ? "< " : "<= ") + bound(max);
  return "any finite number";
}

// ---- TomlTable -----------------------------------------------------------------------------

TomlTable::TomlTable(std::shared_ptr<const State> state) : state_(std::move(state)) {}

const std::string& TomlTable::name() const { return state_->name; }
const std::string& TomlTable::file() const { return state_->file; }
bool TomlTable::is_root() const { return state_->root; }

SourcePlace TomlTable::place() const {
  if (state_->root) return {1, 1};
  const SourcePlace at = place_of(state_->table->source());
  return at.line > 0 ? at : state_->fallback;
}

SourcePlace TomlTable::place(std::string_view key) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return place();
  const SourcePlace at = place_of(node->source());
  return at.line > 0 ? at : place();
}

SourcePlace TomlTable::place(std::string_view key, std::size_t index) const {
  const toml::node* node = state_->table->get(key);
  const toml::array* array = node ? node->as_array() : nullptr;
  if (!array || index >= array->size()) return place(key);
  const SourcePlace at = place_of((*array)[index].source());
  return at.line > 0 ? at : place(key);
}

bool TomlTable::has(std::string_view key) const { return state_->table->contains(key); }

std::vector<std::string> TomlTable::keys() const {
  std::vector<std::string> out;
  for (auto&& [key, node] : *state_->table) {
    (void)node;
    out.emplace_back(key.str());
  }
  return out;
}

void TomlTable::refuse_unknown_keys(const std::vector<std::string>& known) const {
  for (auto&& [key, node] : *state_->table) {
    (void)node;
    const std::string text(key.str());
    if (std::find(known.begin(), known.end(), text) != known.end()) continue;
    const std::string suggestion = closest_name(text, known);
    const std::string hint = suggestion.empty() ? "" : "did you mean '" + suggestion + "'? ";
    SourcePlace at = place_of(key.source());
    if (at.line == 0) at = place();
    if (state_->root)
      fail_at(at, "unknown table or key '" + text + "' at the top level",
              hint + "known tables: " + join(known));
    fail_at(at, "unknown key '" + text + "' in [" + state_->name + "]", hint + "known keys: " + join(known));
  }
}

TomlTable TomlTable::renamed(std::string new_name) const {
  auto state = std::make_shared<State>(*state_);
  state->name = std::move(new_name);
  return TomlTable(std::move(state));
}

void TomlTable::fail(std::string_view key, const std::string& problem, const std::string& advice) const {
  fail_at(place(key), problem, advice);
}

void TomlTable::fail(const std::string& problem, const std::string& advice) const {
  fail_at(place(), problem, advice);
}

void TomlTable::fail_at(SourcePlace at, const std::string& problem, const std::string& advice) const {
  throw TomlError(state_->file, at, problem, advice);
}

void TomlTable::missing(std::string_view key, const std::string& advice) const {
  if (state_->root) fail("missing table [" + std::string(key) + "]", advice);
  fail("missing key '" + std::string(key) + "' in [" + state_->name + "]", advice);
}

namespace {

// The typed reads, shared by the getters: the node is present.
struct Reader {
  const TomlTable& in;
  std::string_view key;
  const toml::node& node;

  std::string what() const { return std::string(key) + " in [" + in.name() + "]"; }

  [[noreturn]] void wrong_type(const std::string& expected) const {
    in.fail(key, what() + " is " + type_name(node) + ", expected " + expected,
            "write " + std::string(key) + " as " + expected);
  }
};

std::string range_problem(const std::string& shown, const Range& range) {
  const bool lower_only = std::isfinite(range.min) && !std::isfinite(range.max);
  if (lower_only && range.min == 0) return shown + (range.min_open ? " must be positive" : " must not be negative");
  if (lower_only) return shown + " must be " + range.interval();
  return shown + " is outside " + range.interval();
}

std::string range_advice(const Range& range) {
  const bool bounded = std::isfinite(range.min) && std::isfinite(range.max);
  std::string advice = bounded ? "give a value in " + range.interval() : "give a value " + range.interval();
  if (!range.unit.empty()) advice += " " + range.unit;
  return advice;
}

double checked_number(const TomlTable& in, std::string_view key, const toml::node& node,
                      const Range& range, SourcePlace at, const std::string& shown_name) {
  const Reader reader{in, key, node};
  if (!node.is_number()) {
    if (shown_name.empty()) reader.wrong_type("a number");
    in.fail_at(at, shown_name + " in [" + in.name() + "] is " + type_name(node) + ", expected a number",
               "write every element of " + std::string(key) + " as a number");
  }
  const double value = node.value<double>().value_or(0.0);
  const std::string shown = (shown_name.empty() ? std::string(key) : shown_name) + " = " +
                            (node.is_integer() ? format_integer(node.as_integer()->get()) : format_number(value));
  const std::string where = " in [" + in.name() + "]";
  if (!std::isfinite(value)) in.fail_at(at, shown + where + " is not finite", "give a finite number");
  if (!range.contains(value)) in.fail_at(at, range_problem(shown + where, range), range_advice(range));
  return value;
}

const toml::array& checked_array(const TomlTable& in, std::string_view key, const toml::node& node,
                                 const Count& count, const std::string& element) {
  const Reader reader{in, key, node};
  const std::string expected = "an array of " + element;
  const toml::array* array = node.as_array();
  if (!array) reader.wrong_type(expected);
  if (array->size() < count.min || array->size() > count.max) {
    std::string wanted;
    if (count.min == count.max) wanted = std::to_string(count.min);
    else if (count.max == std::numeric_limits<std::size_t>::max()) wanted = "at least " + std::to_string(count.min);
    else wanted = std::to_string(count.min) + " to " + std::to_string(count.max);
    in.fail(key, reader.what() + " has " + std::to_string(array->size()) + " elements, expected " + wanted,
            "write it as " + expected);
  }
  return *array;
}

// Elements counted from 1, as the operator counts them.
std::string element_name(std::string_view key, std::size_t index) {
  return std::string(key) + " (element " + std::to_string(index + 1) + ")";
}

}  // namespace

std::optional<std::string> TomlTable::string(std::string_view key) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  if (!node->is_string()) Reader{*this, key, *node}.wrong_type("a string");
  return node->as_string()->get();
}
std::string TomlTable::string(std::string_view key, const Required& required) const {
  auto value = string(key);
  if (!value) missing(key, required.todo);
  return std::move(*value);
}
std::string TomlTable::string(std::string_view key, std::string fallback) const {
  return string(key).value_or(std::move(fallback));
}

std::optional<bool> TomlTable::boolean(std::string_view key) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  if (!node->is_boolean()) Reader{*this, key, *node}.wrong_type("true or false");
  return node->as_boolean()->get();
}
bool TomlTable::boolean(std::string_view key, const Required& required) const {
  const auto value = boolean(key);
  if (!value) missing(key, required.todo);
  return *value;
}
bool TomlTable::boolean(std::string_view key, bool fallback) const { return boolean(key).value_or(fallback); }

std::optional<std::int64_t> TomlTable::integer(std::string_view key, const IntRange& range) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  if (!node->is_integer()) Reader{*this, key, *node}.wrong_type("an integer");
  const std::int64_t value = node->as_integer()->get();
  if (!range.contains(value)) {
    const std::string shown = std::string(key) + " = " + format_integer(value) + " in [" + name() + "]";
    const bool lower_only = range.max == std::numeric_limits<std::int64_t>::max();
    if (lower_only)
      fail(key, shown + " must be >= " + format_integer(range.min),
           "give an integer >= " + format_integer(range.min));
    fail(key, shown + " is outside [" + format_integer(range.min) + ", " + format_integer(range.max) + "]",
         "give an integer from " + format_integer(range.min) + " to " + format_integer(range.max));
  }
  return value;
}
std::int64_t TomlTable::integer(std::string_view key, const Required& required, const IntRange& range) const {
  const auto value = integer(key, range);
  if (!value) missing(key, required.todo);
  return *value;
}
std::int64_t TomlTable::integer(std::string_view key, std::int64_t fallback, const IntRange& range) const {
  return integer(key, range).value_or(fallback);
}

std::optional<double> TomlTable::number(std::string_view key, const Range& range) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  return checked_number(*this, key, *node, range, place(key), "");
}
double TomlTable::number(std::string_view key, const Required& required, const Range& range) const {
  const auto value = number(key, range);
  if (!value) missing(key, required.todo);
  return *value;
}
double TomlTable::number(std::string_view key, double fallback, const Range& range) const {
  return number(key, range).value_or(fallback);
}

std::optional<std::vector<double>> TomlTable::numbers(std::string_view key, const Count& count,
                                                      const Range& each) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  const toml::array& array = checked_array(*this, key, *node, count, "numbers");
  std::vector<double> values;
  values.reserve(array.size());
  for (std::size_t i = 0; i < array.size(); ++i)
    values.push_back(checked_number(*this, key, array[i], each, place(key, i), element_name(key, i)));
  return values;
}

std::optional<std::pair<double, double>> TomlTable::interval(std::string_view key, const Range& range) const {
  const auto values = numbers(key, Count::exactly(2), range);
  if (!values) return std::nullopt;
  const double lo = (*values)[0], hi = (*values)[1];
  if (!(lo < hi))
    fail(key,
         std::string(key) + " = [" + format_number(lo) + ", " + format_number(hi) + "] in [" + name() +
             "] has min >= max",
         "write [min, max] with min < max" + (range.unit.empty() ? std::string() : ", in " + range.unit));
  return std::pair{lo, hi};
}
std::pair<double, double> TomlTable::interval(std::string_view key, const Required& required,
                                              const Range& range) const {
  const auto value = interval(key, range);
  if (!value) missing(key, required.todo);
  return *value;
}

std::optional<std::vector<std::string>> TomlTable::strings(std::string_view key, const Count& count) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  const toml::array& array = checked_array(*this, key, *node, count, "strings");
  std::vector<std::string> values;
  values.reserve(array.size());
  for (std::size_t i = 0; i < array.size(); ++i) {
    if (!array[i].is_string())
      fail_at(place(key, i),
              element_name(key, i) + " in [" + name() + "] is " + type_name(array[i]) + ", expected a string",
              "write every element of " + std::string(key) + " as a string");
    values.push_back(array[i].as_string()->get());
  }
  return values;
}

namespace {

[[noreturn]] void not_a_choice(const TomlTable& in, SourcePlace at, const std::string& shown,
                               const std::string& value, const std::vector<std::string>& names) {
  const std::string suggestion = closest_name(value, names);
  in.fail_at(at, shown + " = " + quoted(value) + " in [" + in.name() + "] is not one of " + join(names, " | "),
             suggestion.empty() ? "write one of " + join(names, ", ") : "did you mean " + quoted(suggestion) + "?");
}

std::optional<std::size_t> index_of(const std::string& value, const std::vector<std::string>& names) {
  const auto it = std::find(names.begin(), names.end(), value);
  if (it == names.end()) return std::nullopt;
  return static_cast<std::size_t>(it - names.begin());
}

}  // namespace

std::optional<std::size_t> TomlTable::choice_index(std::string_view key, const std::vector<std::string>& names) const {
  const auto text = string(key);
  if (!text) return std::nullopt;
  const auto index = index_of(*text, names);
  if (!index) not_a_choice(*this, place(key), std::string(key), *text, names);
  return index;
}

std::optional<std::vector<std::size_t>> TomlTable::choice_indices(std::string_view key,
                                                                  const std::vector<std::string>& names,
                                                                  const Count& count) const {
  const auto texts = strings(key, count);
  if (!texts) return std::nullopt;
  std::vector<std::size_t> indices;
  for (std::size_t i = 0; i < texts->size(); ++i) {
    const auto index = index_of((*texts)[i], names);
    if (!index) not_a_choice(*this, place(key, i), element_name(key, i), (*texts)[i], names);
    indices.push_back(*index);
  }
  return indices;
}

TomlTable::Kind TomlTable::kind(std::string_view key) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return Kind::absent;
  switch (node->type()) {
    case toml::node_type::string: return Kind::string;
    case toml::node_type::integer: return Kind::integer;
    case toml::node_type::floating_point: return Kind::floating;
    case toml::node_type::boolean: return Kind::boolean;
    case toml::node_type::array: return Kind::array;
    case toml::node_type::table: return Kind::table;
    default: return Kind::other;
  }
}

std::optional<TomlTable> TomlTable::open_table(std::string_view key) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  const std::string sub_name = state_->root ? std::string(key) : state_->name + "." + std::string(key);
  if (!node->is_table())
    fail(key, "'" + std::string(key) + "' in [" + state_->name + "] is " + type_name(*node) + ", expected a table",
         "write it as [" + sub_name + "]");
  auto state = std::make_shared<State>();
  state->document = state_->document;
  state->table = node->as_table();
  state->file = state_->file;
  state->name = sub_name;
  state->fallback = place(key);
  return TomlTable(std::move(state));
}

std::optional<TomlTable> TomlTable::table(std::string_view key, const std::vector<std::string>& known) const {
  const toml::node* node = state_->table->get(key);
  if (!node) return std::nullopt;
  const std::string sub_name = state_->root ? std::string(key) : state_->name + "." + std::string(key);
  if (!node->is_table())
    fail(key, "'" + std::string(key) + "' in [" + state_->name + "] is " + type_name(*node) + ", expected a table",
         "write it as [" + sub_name + "]");
  auto state = std::make_shared<State>();
  state->document = state_->document;
  state->table = node->as_table();
  state->file = state_->file;
  state->name = sub_name;
  state->fallback = place(key);
  TomlTable sub(std::move(state));
  sub.refuse_unknown_keys(known);
  return sub;
}

TomlTable TomlTable::table(std::string_view key, const std::vector<std::string>& known,
                           const Required& required) const {
  auto sub = table(key, known);
  if (!sub) missing(key, required.todo);
  return std::move(*sub);
}

std::vector<TomlTable> TomlTable::tables(std::string_view key, const std::vector<std::string>& known) const {
  std::vector<TomlTable> out;
  const toml::node* node = state_->table->get(key);
  if (!node) return out;
  const std::string base = state_->root ? std::string(key) : state_->name + "." + std::string(key);
  const toml::array* array = node->as_array();
  if (!array || !array->is_array_of_tables())
    fail(key, "'" + std::string(key) + "' in [" + state_->name + "] is not an array of tables",
         "write each entry as [[" + base + "]]");
  for (std::size_t i = 0; i < array->size(); ++i) {
    auto state = std::make_shared<State>();
    state->document = state_->document;
    state->table = (*array)[i].as_table();
    state->file = state_->file;
    state->name = base + " " + std::to_string(i + 1);
    state->fallback = place(key, i);
    TomlTable sub(std::move(state));
    sub.refuse_unknown_keys(known);
    out.push_back(std::move(sub));
  }
  return out;
}

// ---- documents -----------------------------------------------------------------------------

TomlTable parse_toml(std::string_view text, const std::string& file) {
  auto document = std::make_shared<toml::table>();
  try {
    *document = toml::parse(text, file);
  } catch (const toml::parse_error& error) {
    SourcePlace at = place_of(error.source());
    if (at.line == 0) at = {1, 1};
    throw TomlError(file, at, "TOML syntax: " + std::string(error.description()), "fix the syntax at this place");
  }
  auto state = std::make_shared<TomlTable::State>();
  state->table = document.get();
  state->document = std::move(document);
  state->file = file;
  state->name = "top level";
  state->root = true;
  state->fallback = {1, 1};
  return TomlTable(std::move(state));
}

std::string read_toml_file(const std::string& path, std::string_view what) {
  std::error_code error;
  if (std::filesystem::is_directory(path, error))
    throw TomlError(path, {}, "is a folder, not a " + std::string(what), "give the path of the .toml file");
  std::ifstream in(path, std::ios::binary);
  if (!in) throw TomlError(path, {}, "cannot read the " + std::string(what), "check the path and its permissions");
  std::ostringstream text;
  text << in.rdbuf();
  return text.str();
}

}  // namespace gonio::protocol
