// One reader for the TOML files gonio reads (rig, plan, fault script): typed getters that know
// where each value sits, range checks, and one error format,
//   FILE:LINE:COL: what is wrong (what to do)
// Unknown keys and tables are refused with the closest known name (edit distance) and the known
// ones listed, so a typo is named as a typo and not as a missing key. toml++ stays behind this
// header: the parsers that use it never see a toml::node.
#pragma once

#include <cstddef>
#include <cstdint>
#include <limits>
#include <memory>
#include <optional>
#include <stdexcept>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace gonio::protocol {

// 1-based line and column in a file; 0 when a problem has no single place (a file that cannot be
// read, a plan that does not fit the rig).
struct SourcePlace {
  int line = 0;
  int column = 0;
};

// A refusal of a TOML file. what() is "FILE:LINE:COL: what is wrong (what to do)", or
// "FILE: ..." without a place. The parsers' own errors (RigError, PlanError, FaultScriptError)
// derive from it, so callers catch the one they know and every message has the same shape.
class TomlError : public std::runtime_error {
 public:
  TomlError(std::string file, SourcePlace at, std::string problem, std::string advice);
  const std::string& file() const { return file_; }
  int line() const { return at_.line; }
  int column() const { return at_.column; }
  const std::string& problem() const { return problem_; }  // what is wrong
  const std::string& advice() const { return advice_; }    // what to do

 protected:
  // A message already put together (e.g. a list of points), about the file as a whole.
  TomlError(std::string file, std::string message);

 private:
  std::string file_;
  SourcePlace at_;
  std::string problem_, advice_;
};

// Builds the message TomlError::what() returns.
std::string toml_message(const std::string& file, SourcePlace at, const std::string& problem,
                         const std::string& advice);

// The closest candidate to `word` by edit distance, or "" when none is close enough to be a
// likely typo (at most 2 edits, or a third of the word's length).
std::string closest_name(std::string_view word, const std::vector<std::string>& candidates);

// A number the shortest way that reads back the same, always with a decimal point or exponent
// ("30.0", "2e-09"), as it would be written in a TOML file.
std::string format_number(double value);

// Bounds on a number (each open or closed), and the unit the advice names ("deg", "seconds").
// Infinite bounds are no bound. Write it with designated initialisers:
//   Range{.min = 0, .min_open = true, .max = 3600, .unit = "seconds"}   // (0, 3600]
struct Range {
  double min = -std::numeric_limits<double>::infinity();
  bool min_open = false;
  double max = std::numeric_limits<double>::infinity();
  bool max_open = false;
  std::string unit{};  // {}: a designated initialiser may leave it out (-Wmissing-field-initializers)

  static Range positive(std::string unit = {}) { return {0.0, true, kInf, false, std::move(unit)}; }
  static Range non_negative(std::string unit = {}) { return {0.0, false, kInf, false, std::move(unit)}; }
  bool contains(double value) const;
  std::string interval() const;  // "(0, 3600]", "> 0", ">= 1"

 private:
  static constexpr double kInf = std::numeric_limits<double>::infinity();
};

// Closed bounds on an integer.
struct IntRange {
  std::int64_t min = std::numeric_limits<std::int64_t>::min();
  std::int64_t max = std::numeric_limits<std::int64_t>::max();
  bool contains(std::int64_t value) const { return value >= min && value <= max; }
};

// How many elements an array may have.
struct Count {
  std::size_t min = 1;
  std::size_t max = std::numeric_limits<std::size_t>::max();
  static Count exactly(std::size_t n) { return {n, n}; }
  static Count any() { return {0, std::numeric_limits<std::size_t>::max()}; }
};

// Marks a getter's value as required; `todo` says what to write when it is missing.
struct Required {
  explicit Required(std::string what_to_do) : todo(std::move(what_to_do)) {}
  std::string todo;
};

// A name in the file and the value it stands for (an enum, usually).
template <typename T>
using Names = std::vector<std::pair<std::string, T>>;

// One table of a parsed file, with the name messages give it ("axis 2", "sweep.outgoing 1",
// "top level"). A cheap view: copies share the parsed document and keep it alive. Getters:
//   x(key)            optional: std::nullopt when absent
//   x(key, Required)  required: a missing key is refused with Required::todo
//   x(key, fallback)  defaulted: the fallback when absent
// A present value of the wrong type or out of range is always refused, at the value's place.
class TomlTable {
 public:
  const std::string& name() const;
  const std::string& file() const;
  bool is_root() const;
  SourcePlace place() const;                     // the table's header (1:1 for the top level)
  SourcePlace place(std::string_view key) const;  // the value's place, or the table's if absent
  SourcePlace place(std::string_view key, std::size_t index) const;  // an array element's
  bool has(std::string_view key) const;
  std::vector<std::string> keys() const;  // in file order
  // What the key holds (absent when it is not there), for tables whose values may take several
  // forms (a profile's register: an address, or { address, words }).
  enum class Kind { absent, string, integer, floating, boolean, array, table, other };
  Kind kind(std::string_view key) const;

  // Refuses the first key (file order) not in `known`: "unknown key 'sped' in [axis 1] (did you
  // mean 'speed'? known keys: ...)"; at the top level "unknown table or key ...".
  void refuse_unknown_keys(const std::vector<std::string>& known) const;
  // The same table under another name (e.g. "forbidden 1 of kind sample_grazing").
  TomlTable renamed(std::string name) const;

  // Refusals in the one format: at a key's value (or the table when absent), at the table's
  // header, or anywhere in the file.
  [[noreturn]] void fail(std::string_view key, const std::string& problem, const std::string& advice) const;
  [[noreturn]] void fail(const std::string& problem, const std::string& advice) const;
  [[noreturn]] void fail_at(SourcePlace at, const std::string& problem, const std::string& advice) const;
  [[noreturn]] void missing(std::string_view key, const std::string& advice) const;

  std::optional<std::string> string(std::string_view key) const;
  std::string string(std::string_view key, const Required& required) const;
  std::string string(std::string_view key, std::string fallback) const;

  std::optional<bool> boolean(std::string_view key) const;
  bool boolean(std::string_view key, const Required& required) const;
  bool boolean(std::string_view key, bool fallback) const;

  // An integer; a float (even 1.0) is refused.
  std::optional<std::int64_t> integer(std::string_view key, const IntRange& range = {}) const;
  std::int64_t integer(std::string_view key, const Required& required, const IntRange& range = {}) const;
  std::int64_t integer(std::string_view key, std::int64_t fallback, const IntRange& range = {}) const;

  // A finite number; an integer is accepted.
  std::optional<double> number(std::string_view key, const Range& range = {}) const;
  double number(std::string_view key, const Required& required, const Range& range = {}) const;
  double number(std::string_view key, double fallback, const Range& range = {}) const;

  // [min, max]: two numbers, each in `range`, min < max.
  std::optional<std::pair<double, double>> interval(std::string_view key, const Range& range = {}) const;
  std::pair<double, double> interval(std::string_view key, const Required& required,
                                     const Range& range = {}) const;

  // Arrays: element count in `count`, each element typed (and in `each`) at its own place.
  std::optional<std::vector<double>> numbers(std::string_view key, const Count& count = {},
                                             const Range& each = {}) const;
  std::optional<std::vector<std::string>> strings(std::string_view key, const Count& count = {}) const;

  // A string that must be one of `names`: "driver = "modbus-udp" in [axis 1] is not one of
  // modbus-tcp | modbus-rtu (did you mean "modbus-tcp"?)".
  template <typename T>
  std::optional<T> choice(std::string_view key, const Names<T>& names) const {
    const auto index = choice_index(key, names_of(names));
    if (!index) return std::nullopt;
    return names[*index].second;
  }
  template <typename T>
  T choice(std::string_view key, const Names<T>& names, const Required& required) const {
    const auto value = choice(key, names);
    if (!value) missing(key, required.todo);
    return *value;
  }
  template <typename T>
  T choice(std::string_view key, const Names<T>& names, T fallback) const {
    return choice(key, names).value_or(std::move(fallback));
  }
  // An array of such strings.
  template <typename T>
  std::optional<std::vector<T>> choices(std::string_view key, const Names<T>& names,
                                        const Count& count = {}) const {
    const auto indices = choice_indices(key, names_of(names), count);
    if (!indices) return std::nullopt;
    std::vector<T> values;
    for (std::size_t index : *indices) values.push_back(names[index].second);
    return values;
  }

  // Sub-tables ([sample], [sweep.refine], inline tables) and arrays of tables ([[axis]]), their
  // keys checked against `known`. A key that holds something else is refused.
  std::optional<TomlTable> table(std::string_view key, const std::vector<std::string>& known) const;
  TomlTable table(std::string_view key, const std::vector<std::string>& known,
                  const Required& required) const;
  // Named "KEY N" (1-based); empty when the key is absent.
  std::vector<TomlTable> tables(std::string_view key, const std::vector<std::string>& known) const;
  // A sub-table whose keys are names the caller defines (a profile's [registers]): not checked
  // here. A key that holds something else is refused.
  std::optional<TomlTable> open_table(std::string_view key) const;

  struct State;  // defined in toml_reader.cpp; holds the toml++ table
  explicit TomlTable(std::shared_ptr<const State> state);

 private:
  template <typename T>
  static std::vector<std::string> names_of(const Names<T>& names) {
    std::vector<std::string> out;
    out.reserve(names.size());
    for (const auto& entry : names) out.push_back(entry.first);
    return out;
  }
  std::optional<std::size_t> choice_index(std::string_view key, const std::vector<std::string>& names) const;
  std::optional<std::vector<std::size_t>> choice_indices(std::string_view key,
                                                         const std::vector<std::string>& names,
                                                         const Count& count) const;
  std::shared_ptr<const State> state_;
};

// Parses `text` as TOML; a syntax error is a TomlError at its place ("TOML syntax: ..."). `file`
// names the source in every message. The top level is not checked: call refuse_unknown_keys.
TomlTable parse_toml(std::string_view text, const std::string& file);

// The whole text of a file; a folder or a file that cannot be read is a TomlError naming `path`
// and `what` ("rig file", "plan file", "fault script").
std::string read_toml_file(const std::string& path, std::string_view what);

}  // namespace gonio::protocol
