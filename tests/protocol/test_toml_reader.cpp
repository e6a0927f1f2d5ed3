// The one TOML table reader (protocol/toml_reader.hpp) that rig, plan and fault files share: each
// getter's refusals with the value's place in FILE:LINE:COL, required / optional / defaulted
// values, range checks, unknown keys and tables with did-you-mean, and the document's lifetime.
#include "gonio/protocol/toml_reader.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <optional>
#include <string>
#include <vector>

namespace gp = gonio::protocol;

namespace {

enum class Colour { red, green, blue };
const gp::Names<Colour> kColours = {{"red", Colour::red}, {"green", Colour::green}, {"blue", Colour::blue}};

// [t] of a small document, its first line at line 2 ("[t]" is line 1).
gp::TomlTable table_t(const std::string& body) {
  return *gp::parse_toml("[t]\n" + body, "f.toml").table("t", {"a", "b", "c", "n", "s", "list", "pair", "sub"});
}

// The TomlError `read` throws: fails the test when it throws nothing or something else.
template <typename Read>
gp::TomlError refusal(Read read) {
  try {
    read();
  } catch (const gp::TomlError& error) {
    return error;
  }
  ADD_FAILURE() << "accepted";
  return gp::TomlError("none", {}, "accepted", "");
}

void expect_refused(const gp::TomlError& error, int line, int column, const std::string& message) {
  EXPECT_EQ(error.line(), line) << error.what();
  EXPECT_EQ(error.column(), column) << error.what();
  EXPECT_EQ(std::string(error.what()), message);
}

}  // namespace

TEST(TomlReader, MessagesHaveOneFormatWithThePlace) {
  const gp::TomlTable t = table_t("a = 1\ns = \"x\"\n");
  const gp::TomlError error = refusal([&] { t.integer("s"); });
  expect_refused(error, 3, 5, "f.toml:3:5: s in [t] is a string, expected an integer (write s as an integer)");
  EXPECT_EQ(error.file(), "f.toml");
  EXPECT_EQ(error.problem(), "s in [t] is a string, expected an integer");
  EXPECT_EQ(error.advice(), "write s as an integer");
  // A problem without a place: "FILE: what (what to do)".
  EXPECT_STREQ(gp::TomlError("f.toml", {}, "is empty", "write something").what(), "f.toml: is empty (write something)");
  // Refusals the parsers make themselves come out the same way.
  expect_refused(refusal([&] { t.fail("a", "a is odd", "give an even a"); }), 2, 5, "f.toml:2:5: a is odd (give an even a)");
  expect_refused(refusal([&] { t.fail("a is odd", "give an even a"); }), 1, 1, "f.toml:1:1: a is odd (give an even a)");
}

TEST(TomlReader, SyntaxErrorsPointAtTheirPlace) {
  const gp::TomlError error = refusal([] { gp::parse_toml("a = 1\nb = = 2\n", "bad.toml"); });
  EXPECT_EQ(error.line(), 2) << error.what();
  EXPECT_EQ(std::string(error.what()).rfind("bad.toml:2:", 0), 0u) << error.what();
  EXPECT_NE(std::string(error.what()).find("TOML syntax: "), std::string::npos) << error.what();
  EXPECT_EQ(std::string(error.what()).back(), ')');
}

TEST(TomlReader, RequiredOptionalAndDefaultedValues) {
  const gp::TomlTable t = table_t("a = 2\n");
  EXPECT_EQ(t.integer("a"), 2);
  EXPECT_EQ(t.integer("b"), std::nullopt);
  EXPECT_EQ(t.integer("b", 7), 7);
  EXPECT_EQ(t.integer("a", 7), 2);
  EXPECT_EQ(t.number("b", 0.5), 0.5);
  EXPECT_EQ(t.string("b", "fallback"), "fallback");
  EXPECT_TRUE(t.boolean("b", true));
  EXPECT_EQ(t.choice("b", kColours, Colour::green), Colour::green);
  // A missing required value: at the table's header, with the caller's advice.
  expect_refused(refusal([&] { t.number("b", gp::Required("give b in metres")); }), 1, 1,
                 "f.toml:1:1: missing key 'b' in [t] (give b in metres)");
  // A missing required table: "missing table".
  const gp::TomlTable root = gp::parse_toml("x = 1\n", "r.toml");
  expect_refused(refusal([&] { root.table("t", {"a"}, gp::Required("add [t]")); }), 1, 1,
                 "r.toml:1:1: missing table [t] (add [t])");
}

TEST(TomlReader, StringsAndBooleansRefuseOtherTypes) {
  const gp::TomlTable t = table_t("a = 1\nb = \"yes\"\n");
  expect_refused(refusal([&] { t.string("a"); }), 2, 5,
                 "f.toml:2:5: a in [t] is an integer, expected a string (write a as a string)");
  expect_refused(refusal([&] { t.boolean("b"); }), 3, 5,
                 "f.toml:3:5: b in [t] is a string, expected true or false (write b as true or false)");
  EXPECT_EQ(table_t("s = \"x\"\n").string("s", gp::Required("")), "x");
}

TEST(TomlReader, AnIntegerIsNeverAFloat) {
  const gp::TomlTable t = table_t("a = 1.0\nb = 300\nc = -2\n");
  expect_refused(refusal([&] { t.integer("a"); }), 2, 5,
                 "f.toml:2:5: a in [t] is a float, expected an integer (write a as an integer)");
  EXPECT_EQ(t.integer("b", gp::IntRange{1, 300}), 300);
  expect_refused(refusal([&] { t.integer("b", gp::IntRange{1, 247}); }), 3, 5,
                 "f.toml:3:5: b = 300 in [t] is outside [1, 247] (give an integer from 1 to 247)");
  expect_refused(refusal([&] { t.integer("c", gp::IntRange{0}); }), 4, 5,
                 "f.toml:4:5: c = -2 in [t] must be >= 0 (give an integer >= 0)");
}

TEST(TomlReader, ANumberMayBeAnIntegerButMustBeFiniteAndInRange) {
  const gp::TomlTable t = table_t("a = 3\nb = inf\nc = nan\nn = \"3\"\ns = -0.5\n");
  EXPECT_EQ(t.number("a"), 3.0);
  expect_refused(refusal([&] { t.number("b"); }), 3, 5, "f.toml:3:5: b = inf in [t] is not finite (give a finite number)");
  EXPECT_NE(std::string(refusal([&] { t.number("c"); }).what()).find("is not finite"), std::string::npos);
  expect_refused(refusal([&] { t.number("n"); }), 5, 5,
                 "f.toml:5:5: n in [t] is a string, expected a number (write n as a number)");
  expect_refused(refusal([&] { t.number("s", gp::Range::positive("deg/s")); }), 6, 5,
                 "f.toml:6:5: s = -0.5 in [t] must be positive (give a value > 0 deg/s)");
  expect_refused(refusal([&] { t.number("s", gp::Range::non_negative("seconds")); }), 6, 5,
                 "f.toml:6:5: s = -0.5 in [t] must not be negative (give a value >= 0 seconds)");
  expect_refused(refusal([&] { t.number("a", gp::Range{.min = 0, .min_open = true, .max = 1, .unit = "m"}); }), 2, 5,
                 "f.toml:2:5: a = 3 in [t] is outside (0, 1] (give a value in (0, 1] m)");
  expect_refused(refusal([&] { t.number("a", gp::Range{.min = 5}); }), 2, 5,
                 "f.toml:2:5: a = 3 in [t] must be >= 5 (give a value >= 5)");
  // The bounds are what they say: closed includes, open excludes.
  EXPECT_EQ(t.number("a", gp::Range{.min = 3, .max = 3}), 3.0);
  EXPECT_THROW(t.number("a", gp::Range{.min = 3, .min_open = true}), gp::TomlError);
  EXPECT_THROW(t.number("a", gp::Range{.max = 3, .max_open = true}), gp::TomlError);
}

TEST(TomlReader, ArraysCheckTheirLengthAndEachElementAtItsPlace) {
  const gp::TomlTable t = table_t("list = [1, 2.5, -3]\npair = [2.0, 1.0]\na = []\nb = [1, \"x\"]\nn = 4\n");
  EXPECT_EQ(t.numbers("list"), (std::vector<double>{1, 2.5, -3}));
  expect_refused(refusal([&] { t.numbers("list", gp::Count{}, gp::Range::non_negative()); }), 2, 17,
                 "f.toml:2:17: list (element 3) = -3 in [t] must not be negative (give a value >= 0)");
  expect_refused(refusal([&] { t.numbers("b"); }), 5, 9,
                 "f.toml:5:9: b (element 2) in [t] is a string, expected a number (write every element of b as a number)");
  expect_refused(refusal([&] { t.numbers("a"); }), 4, 5,
                 "f.toml:4:5: a in [t] has 0 elements, expected at least 1 (write it as an array of numbers)");
  EXPECT_EQ(t.numbers("a", gp::Count::any()), std::vector<double>{});
  expect_refused(refusal([&] { t.numbers("list", gp::Count::exactly(2)); }), 2, 8,
                 "f.toml:2:8: list in [t] has 3 elements, expected 2 (write it as an array of numbers)");
  expect_refused(refusal([&] { t.numbers("n"); }), 6, 5,
                 "f.toml:6:5: n in [t] is an integer, expected an array of numbers (write n as an array of numbers)");
  expect_refused(refusal([&] { t.strings("b"); }), 5, 6,
                 "f.toml:5:6: b (element 1) in [t] is an integer, expected a string (write every element of b as a string)");
  // [min, max] pairs.
  EXPECT_EQ(t.interval("absent"), std::nullopt);
  expect_refused(refusal([&] { t.interval("list"); }), 2, 8,
                 "f.toml:2:8: list in [t] has 3 elements, expected 2 (write it as an array of numbers)");
  expect_refused(refusal([&] { t.interval("pair", gp::Range{.unit = "degrees"}); }), 3, 8,
                 "f.toml:3:8: pair = [2.0, 1.0] in [t] has min >= max (write [min, max] with min < max, in degrees)");
  const gp::TomlTable good = table_t("pair = [-1, 2.5]\n");
  EXPECT_EQ(good.interval("pair", gp::Required("")), (std::pair<double, double>{-1.0, 2.5}));
}

TEST(TomlReader, ChoicesSuggestTheClosestName) {
  const gp::TomlTable t = table_t("a = \"gren\"\nb = \"purple\"\nc = \"blue\"\nlist = [\"red\", \"bleu\"]\nn = 3\n");
  EXPECT_EQ(t.choice("c", kColours), Colour::blue);
  expect_refused(refusal([&] { t.choice("a", kColours); }), 2, 5,
                 "f.toml:2:5: a = \"gren\" in [t] is not one of red | green | blue (did you mean \"green\"?)");
  // Nothing close: the names to choose from, no guess.
  expect_refused(refusal([&] { t.choice("b", kColours); }), 3, 5,
                 "f.toml:3:5: b = \"purple\" in [t] is not one of red | green | blue (write one of red, green, blue)");
  expect_refused(refusal([&] { t.choices("list", kColours); }), 5, 16,
                 "f.toml:5:16: list (element 2) = \"bleu\" in [t] is not one of red | green | blue (did you mean \"blue\"?)");
  expect_refused(refusal([&] { t.choice("n", kColours); }), 6, 5,
                 "f.toml:6:5: n in [t] is an integer, expected a string (write n as a string)");
  expect_refused(refusal([&] { t.choice("absent", kColours, gp::Required("pick a colour")); }), 1, 1,
                 "f.toml:1:1: missing key 'absent' in [t] (pick a colour)");
}

TEST(TomlReader, UnknownKeysAndTablesAreRefusedWithDidYouMean) {
  const gp::TomlTable root = gp::parse_toml("[axis]\nname = \"x\"\nsped = 3\n", "k.toml");
  expect_refused(refusal([&] { root.table("axis", {"name", "speed", "settle"}); }), 3, 1,
                 "k.toml:3:1: unknown key 'sped' in [axis] (did you mean 'speed'? known keys: name, speed, settle)");
  expect_refused(refusal([&] { root.table("axis", {"name", "acceleration"}); }), 3, 1,
                 "k.toml:3:1: unknown key 'sped' in [axis] (known keys: name, acceleration)");
  const gp::TomlTable top = gp::parse_toml("[apperture]\nx = 1\n", "k.toml");
  expect_refused(refusal([&] { top.refuse_unknown_keys({"aperture", "sample"}); }), 1, 2,
                 "k.toml:1:2: unknown table or key 'apperture' at the top level (did you mean 'aperture'? known "
                 "tables: aperture, sample)");
  EXPECT_NO_THROW(top.refuse_unknown_keys({"apperture"}));
  // A renamed view names the table its way in the refusal.
  const gp::TomlTable renamed = root.table("axis", {"name", "sped"})->renamed("axis of kind slow");
  expect_refused(refusal([&] { renamed.refuse_unknown_keys({"name"}); }), 3, 1,
                 "k.toml:3:1: unknown key 'sped' in [axis of kind slow] (known keys: name)");
}

TEST(TomlReader, TablesAndArraysOfTablesAreNamedForMessages) {
  const gp::TomlTable root = gp::parse_toml(
      "[sweep]\nrefine = { near = { step = \"x\" } }\n[[sweep.outgoing]]\nstep = 1\n[[sweep.outgoing]]\nstep = -1\n"
      "[[axis]]\nunit = 1\nname = 2\n",
      "a.toml");
  const gp::TomlTable sweep = *root.table("sweep", {"refine", "outgoing"});
  EXPECT_EQ(sweep.name(), "sweep");
  const gp::TomlTable near = *sweep.table("refine", {"near"})->table("near", {"step"});
  expect_refused(refusal([&] { near.number("step"); }), 2, 28,
                 "a.toml:2:28: step in [sweep.refine.near] is a string, expected a number (write step as a number)");
  const auto outgoing = sweep.tables("outgoing", {"step"});
  ASSERT_EQ(outgoing.size(), 2u);
  EXPECT_EQ(outgoing[1].name(), "sweep.outgoing 2");
  EXPECT_EQ(outgoing[1].place().line, 5);
  expect_refused(refusal([&] { outgoing[1].number("step", gp::Range::positive()); }), 6, 8,
                 "a.toml:6:8: step = -1 in [sweep.outgoing 2] must be positive (give a value > 0)");
  expect_refused(refusal([&] { root.tables("axis", {"unit"}); }), 9, 1,
                 "a.toml:9:1: unknown key 'name' in [axis 1] (known keys: unit)");
  EXPECT_TRUE(root.tables("absent", {}).empty());
  // A key that holds something else than the table asked for.
  const gp::TomlTable values = gp::parse_toml("axis = 3\nsample = [1]\n", "v.toml");
  expect_refused(refusal([&] { values.tables("axis", {}); }), 1, 8,
                 "v.toml:1:8: 'axis' in [top level] is not an array of tables (write each entry as [[axis]])");
  expect_refused(refusal([&] { values.table("sample", {}); }), 2, 10,
                 "v.toml:2:10: 'sample' in [top level] is an array, expected a table (write it as [sample])");
}

TEST(TomlReader, AViewKeepsItsDocumentAlive) {
  std::optional<gp::TomlTable> kept;
  {
    const gp::TomlTable root = gp::parse_toml("[t]\nx = 1.5\n", "alive.toml");
    kept = root.table("t", {"x"});
  }  // the root view is gone; the table view still holds the parsed document
  EXPECT_EQ(kept->number("x"), 1.5);
  EXPECT_EQ(kept->file(), "alive.toml");
  EXPECT_EQ(kept->keys(), std::vector<std::string>{"x"});
}

TEST(TomlReader, ClosestNameSuggestsOnlyLikelyTypos) {
  EXPECT_EQ(gp::closest_name("sped", {"speed", "settle"}), "speed");
  EXPECT_EQ(gp::closest_name("modbus-udp", {"modbus-tcp", "modbus-rtu"}), "modbus-tcp");
  EXPECT_EQ(gp::closest_name("seed", {"fault"}), "");
  EXPECT_EQ(gp::closest_name("anything", {}), "");
}

TEST(TomlReader, ReadingAFileNamesItWhenItCannot) {
  expect_refused(refusal([] { gp::read_toml_file("/nonexistent/x.toml", "plan file"); }), 0, 0,
                 "/nonexistent/x.toml: cannot read the plan file (check the path and its permissions)");
  expect_refused(refusal([] { gp::read_toml_file("/", "rig file"); }), 0, 0,
                 "/: is a folder, not a rig file (give the path of the .toml file)");
}

TEST(TomlReader, NumbersAreWrittenAsTomlFloats) {
  EXPECT_EQ(gp::format_number(30.0), "30.0");
  EXPECT_EQ(gp::format_number(2e-9), "2e-09");
  EXPECT_EQ(gp::format_number(0.1), "0.1");
  EXPECT_EQ(gp::Range{}.interval(), "any finite number");
  EXPECT_EQ((gp::Range{.min = -90, .min_open = true, .max = 90, .max_open = true}).interval(), "(-90, 90)");
  EXPECT_EQ(gp::Range::positive().interval(), "> 0");
  EXPECT_EQ((gp::Range{.min = 1e-6}).interval(), ">= 1e-06");
}
