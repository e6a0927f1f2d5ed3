// Every fuzz seed and every saved crash input, replayed through the fuzz targets' entry points.
// A file whose name contains ".refused" must be refused; every other one must be accepted, so a
// seed that stops reaching the parser's accepting path (or a fix that changes a verdict) shows.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>
#include <set>
#include <string>
#include <vector>

#include "entry_points.hpp"

namespace fs = std::filesystem;
using gonio::fuzz::Outcome;

namespace {

std::vector<std::uint8_t> read_bytes(const fs::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

// Replays every file of folder/<target>; returns the "<target>/<file>" names it replayed.
std::set<std::string> replay(const fs::path& folder, const gonio::fuzz::Target& target) {
  const fs::path dir = folder / std::string(target.name);
  if (!fs::is_directory(dir)) return {};
  std::set<std::string> replayed;
  for (const fs::directory_entry& entry : fs::directory_iterator(dir)) {
    if (!entry.is_regular_file()) continue;
    const std::string name = entry.path().filename().string();
    SCOPED_TRACE(std::string(target.name) + ": " + entry.path().string());
    const std::vector<std::uint8_t> bytes = read_bytes(entry.path());
    const Outcome expected =
        name.find(".refused") != std::string::npos ? Outcome::refused : Outcome::accepted;
    EXPECT_EQ(target.run(bytes), expected) << (expected == Outcome::refused ? "expected a refusal"
                                                                            : "expected acceptance");
    replayed.insert(std::string(target.name) + "/" + name);
  }
  return replayed;
}

// The inputs README.md's table lists: its rows' first cells, `<target>/<file>`.
std::set<std::string> listed_in_readme(const fs::path& readme) {
  std::ifstream in(readme);
  std::set<std::string> listed;
  // A row "| `target/file` | ...": the first cell, a path with one slash, between backquotes.
  // Plain string work: std::regex trips GCC 12's -Wmaybe-uninitialized in the sanitizer build.
  for (std::string line; std::getline(in, line);) {
    if (line.rfind("| `", 0) != 0) continue;
    const auto end = line.find("` |", 3);
    if (end == std::string::npos) continue;
    const std::string cell = line.substr(3, end - 3);
    const auto slash = cell.find('/');
    if (slash != std::string::npos && slash > 0 && slash + 1 < cell.size() && cell.find('`') == std::string::npos)
      listed.insert(cell);
  }
  return listed;
}

TEST(FuzzSeeds, EveryTargetHasSeedsAndTheyGetTheirVerdict) {
  for (const gonio::fuzz::Target& target : gonio::fuzz::targets()) {
    SCOPED_TRACE(std::string(target.name));
    EXPECT_GE(replay(GONIO_FUZZ_CORPUS, target).size(), 2u) << "every target needs seeds in fuzz/corpus";
  }
}

// Every input the README lists is replayed (a renamed folder or file would otherwise replay
// nothing and pass), and every file replayed is listed there with its bug.
TEST(FuzzRegressions, EverySavedCrashInputReplaysCleanly) {
  const fs::path folder = GONIO_FUZZ_REGRESSIONS;
  const std::set<std::string> listed = listed_in_readme(folder / "README.md");
  ASSERT_GE(listed.size(), 3u) << "README.md's table lists no inputs (is its format `<target>/<file>`?)";
  std::set<std::string> replayed;
  for (const gonio::fuzz::Target& target : gonio::fuzz::targets())
    replayed.merge(replay(folder, target));
  for (const std::string& name : listed)
    EXPECT_TRUE(replayed.contains(name)) << name << " is listed in README.md but was not replayed "
                                         << "(no such file, or its folder is not a fuzz target's name)";
  for (const std::string& name : replayed)
    EXPECT_TRUE(listed.contains(name)) << name << " was replayed but README.md does not list it: add "
                                       << "a row with the bug it found and where it was fixed";
  RecordProperty("replayed", static_cast<int>(replayed.size()));
}

TEST(FuzzEntryPoints, EmptyAndGarbageInputsAreRefused) {
  const std::vector<std::uint8_t> garbage{0xff, 0x00, 0x7b, 0x5b, 0x22, 0x5c};
  for (const gonio::fuzz::Target& target : gonio::fuzz::targets()) {
    SCOPED_TRACE(std::string(target.name));
    EXPECT_EQ(target.run({}), Outcome::refused);
    EXPECT_EQ(target.run(garbage), Outcome::refused);
  }
}

}  // namespace
