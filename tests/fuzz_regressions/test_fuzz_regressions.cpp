// Every fuzz seed and every saved crash input, replayed through the fuzz targets' entry points.
// A file whose name contains ".refused" must be refused; every other one must be accepted, so a
// seed that stops reaching the parser's accepting path (or a fix that changes a verdict) shows.
#include <gtest/gtest.h>

#include <filesystem>
#include <fstream>
#include <iterator>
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

// Replays every file of folder/<target>; returns how many it replayed.
int replay(const fs::path& folder, const gonio::fuzz::Target& target) {
  const fs::path dir = folder / std::string(target.name);
  if (!fs::is_directory(dir)) return 0;
  int count = 0;
  for (const fs::directory_entry& entry : fs::directory_iterator(dir)) {
    if (!entry.is_regular_file()) continue;
    const std::string name = entry.path().filename().string();
    SCOPED_TRACE(std::string(target.name) + ": " + entry.path().string());
    const std::vector<std::uint8_t> bytes = read_bytes(entry.path());
    const Outcome expected =
        name.find(".refused") != std::string::npos ? Outcome::refused : Outcome::accepted;
    EXPECT_EQ(target.run(bytes), expected) << (expected == Outcome::refused ? "expected a refusal"
                                                                            : "expected acceptance");
    ++count;
  }
  return count;
}

TEST(FuzzSeeds, EveryTargetHasSeedsAndTheyGetTheirVerdict) {
  for (const gonio::fuzz::Target& target : gonio::fuzz::targets()) {
    SCOPED_TRACE(std::string(target.name));
    EXPECT_GE(replay(GONIO_FUZZ_CORPUS, target), 2) << "every target needs seeds in fuzz/corpus";
  }
}

TEST(FuzzRegressions, EverySavedCrashInputReplaysCleanly) {
  int total = 0;
  for (const gonio::fuzz::Target& target : gonio::fuzz::targets())
    total += replay(GONIO_FUZZ_REGRESSIONS, target);
  RecordProperty("replayed", total);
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
