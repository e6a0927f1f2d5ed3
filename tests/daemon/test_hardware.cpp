// goniod's wiring of the rig file into driver options (daemon/goniod/hardware.hpp).
#include <gtest/gtest.h>

#include "hardware.hpp"

namespace {

namespace gp = gonio::protocol;

TEST(DetectorOptions, TheRangeSettleIsRigTimeAndTheDriverWaitsWallTime) {
  const gp::Rig rig = gp::load_rig(std::string(GONIO_SOURCE_DIR) + "/rigs/single-interface.toml");
  ASSERT_GT(rig.detector.range_settle, 0.0);
  const auto real = gonio::goniod::detector_options(rig.detector, 1.0);
  EXPECT_DOUBLE_EQ(real.range_settle, rig.detector.range_settle);
  EXPECT_DOUBLE_EQ(real.timeout, rig.detector.timeout);
  EXPECT_EQ(real.identity_prefix, rig.detector.identity);
  EXPECT_FALSE(real.validate()) << real.validate().value_or("");
  // On gonio-sim at x100 the amplifier settles in a hundredth of the wall time; the query
  // deadline stays wall time (a faster clock only answers sooner).
  const auto fast = gonio::goniod::detector_options(rig.detector, 100.0);
  EXPECT_DOUBLE_EQ(fast.range_settle, rig.detector.range_settle / 100.0);
  EXPECT_DOUBLE_EQ(fast.timeout, rig.detector.timeout);
  EXPECT_FALSE(fast.validate()) << fast.validate().value_or("");
  ASSERT_TRUE(rig.monitor.has_value());
  EXPECT_DOUBLE_EQ(gonio::goniod::detector_options(rig.monitor->instrument, 25.0).range_settle,
                   rig.monitor->instrument.range_settle / 25.0);
}

}  // namespace
