// libFuzzer's entry: one executable per target, chosen by GONIO_FUZZ_TARGET (fuzz/CMakeLists.txt).
#include <cstddef>
#include <cstdint>

#include "entry_points.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  (void)gonio::fuzz::GONIO_FUZZ_TARGET(gonio::fuzz::Bytes(data, size));
  return 0;  // refusals are normal; bugs abort inside the entry point or in a sanitizer
}
